"""Shared fixtures: a small LEF model exported to a real ONNX file (random weights, fixed seed)."""

from __future__ import annotations

from pathlib import Path

import pytest

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


@pytest.fixture(scope="session")
def small_model():
    """The small-config LEF reference (seed 0) in eval mode."""
    torch = pytest.importorskip("torch")
    from lef_model import LEF
    from model_fixtures import small_config

    torch.manual_seed(0)
    return LEF(small_config()).eval()


@pytest.fixture(scope="session")
def small_onnx(small_model, tmp_path_factory) -> Path:
    """`small_model` exported by lef_export (checker and parity included) to a temporary .onnx."""
    from lef_export import export_model

    path = tmp_path_factory.mktemp("model") / "small.onnx"
    export_model(small_model, path, training={"note": "random weights, test fixture"}, parity_count=2)
    return path
