"""Shared fixtures: the small LEF model (random weights, torch seed 0) in PyTorch and as the committed
ONNX file tests/fixtures/small.onnx, and the folder of real recordings."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import pytest

# Hypothesis keeps a cache (its example database and a constants cache) under .hypothesis/ of the working
# directory: a test run should leave the checkout as it found it, so it goes to the system's temp folder.
os.environ.setdefault("HYPOTHESIS_STORAGE_DIRECTORY", os.path.join(tempfile.gettempdir(), "lef-hypothesis"))

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = Path(__file__).resolve().parent / "fixtures"
SMALL_ONNX = FIXTURES / "small.onnx"
REAL_DATA_DEFAULT = ROOT.parent / "shared" / "data" / "real"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--real-data", default=None,
                     help="folder of the real LiDAR recordings (default: $LEF_REAL_DATA, else "
                     "../shared/data/real beside the repository)")


@pytest.fixture(scope="session")
def real_data(request: pytest.FixtureRequest) -> Path:
    """The real-data folder from --real-data, $LEF_REAL_DATA or the default; the test skips, saying where it
    looked, when it is absent."""
    given = request.config.getoption("--real-data") or os.environ.get("LEF_REAL_DATA")
    folder = Path(given) if given else REAL_DATA_DEFAULT
    if not folder.is_dir():
        pytest.skip(f"real recordings not found at {folder}: pass --real-data PATH or set LEF_REAL_DATA")
    return folder


@pytest.fixture(scope="session")
def small_model():
    """The small-config LEF reference (seed 0) in eval mode: the weights of tests/fixtures/small.onnx."""
    torch = pytest.importorskip("torch")
    from lef_model import LEF
    from model_fixtures import small_config

    torch.manual_seed(0)
    return LEF(small_config()).eval()


@pytest.fixture(scope="session")
def small_onnx() -> Path:
    """The committed export of `small_model`, checked against its pinned SHA-256 (no torch needed).
    Regenerate both with `python tests/fixtures/make_small_onnx.py`."""
    pinned = (FIXTURES / "small.onnx.sha256").read_text().split()[0]
    if hashlib.sha256(SMALL_ONNX.read_bytes()).hexdigest() != pinned:
        pytest.fail(f"{SMALL_ONNX} does not match its pinned SHA-256; regenerate it with "
                    "python tests/fixtures/make_small_onnx.py")
    return SMALL_ONNX
