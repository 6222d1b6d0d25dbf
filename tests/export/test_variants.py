"""The fp16 and int8 variants of the bundled graph (`lef bench --variants`)."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from lef_export.variants import make_variants, traced_nodes
from lef_runtime.detector import BUNDLED_MODEL, Detector
from lef_sim.sim import SimConfig, iter_sequence


@pytest.mark.slow
def test_fp16_variant_keeps_the_box_refinement_in_float32_and_its_boxes_finite(tmp_path):
    """Every node the box refinement made stays float32 in the fp16 copy, and the copy's vehicle boxes
    on simulated frames are finite (in float16 a box without points came out at NaN, NaN)."""
    refine = traced_nodes(onnx.load(str(BUNDLED_MODEL)))
    assert len(refine) > 100 and any(name.startswith("node_Atan") for name in refine)
    fp16 = make_variants(BUNDLED_MODEL, tmp_path)["fp16"]
    assert f"{len(refine)} refinement nodes" in fp16["kept_fp32"]
    detector = Detector(fp16["path"], threads=2, score_threshold=0.05)
    vehicles = 0
    for frame in iter_sequence(0, 2, SimConfig()):
        found = detector.step(frame.points, frame.pose, frame.timestamp)
        assert np.isfinite(found.boxes).all() and np.isfinite(found.scores).all()
        vehicles += int((found.labels == 0).sum())
    assert vehicles > 0
