"""Checkpoint -> ONNX export with metadata, checker and measured parity."""

from .onnx_export import TOLERANCES, ExportError, Parity, export_model

__all__ = ["TOLERANCES", "ExportError", "Parity", "export_model"]
