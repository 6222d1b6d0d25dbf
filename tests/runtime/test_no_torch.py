"""The runtime, the simulator and the `lef` tools never need torch: every module imports and the bundled
model runs with torch blocked. The studies (diagnose, ablations, turn test) run the PyTorch model: their
commands need the train extra, as `lef train` does."""

from __future__ import annotations

import subprocess
import sys

import pytest

pytest.importorskip("lef_tools", reason="the tools are the root package's, not lef-runtime's")

CODE = """
import importlib, pkgutil, sys
sys.modules["torch"] = None  # any `import torch` now raises ImportError
import lef_runtime, lef_sim, lef_tools
STUDIES = {"lef_tools.diagnose", "lef_tools.ablation", "lef_tools.turn_test"}
for package in (lef_runtime, lef_sim, lef_tools):
    for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if module.name not in STUDIES:
            importlib.import_module(module.name)
from lef_runtime import Detector
from lef_tools.cli import main
from lef_sim.sim import SimConfig, iter_sequence
detector = Detector()
for frame in iter_sequence(5, 2, SimConfig(beams=16, azimuth_steps=500)):
    detections = detector.step(frame.points, frame.pose, frame.timestamp)
assert detections.diagnostics.history_size > 0 and not detections.diagnostics.reset
assert main(["inspect"]) == 0
assert main(["train", "-o", "x"]) == 1  # a clear error naming the train extra, not a traceback
print("ok", sys.modules["torch"])
"""


def test_every_runtime_module_imports_and_the_bundled_model_runs_with_torch_blocked():
    """With `torch` unimportable, all of lef_runtime, lef_sim and lef_tools but the studies import, the
    Detector runs the bundled
    model over two frames, `lef inspect` works and `lef train` refuses with a message instead of a
    traceback."""
    done = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().endswith("ok None")
    assert "needs the training extra" in done.stderr
