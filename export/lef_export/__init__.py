"""Checkpoint -> ONNX export with metadata, checker and measured parity.

The names below load `onnx_export` (and torch) on first use, so that `lef_export.variants` imports
without torch."""

__all__ = ["TOLERANCES", "ExportError", "Parity", "export_model"]


def __getattr__(name: str):
    if name in __all__:
        from . import onnx_export

        return getattr(onnx_export, name)
    raise AttributeError(f"module 'lef_export' has no attribute {name!r}")
