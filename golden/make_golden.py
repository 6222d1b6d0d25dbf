"""Regenerate the golden fixtures: `python golden/make_golden.py` (needs the train extra).

A fixed simulated sequence with a sparser sensor (so the folder stays small) runs through the runtime's
own loop (`Detector`) on the PyTorch reference of the shipped weights; every graph input and output is
recorded. Stored: the raw points (millimetre-rounded), poses, timestamps, the history and motion inputs
of every frame, the reference outputs, and a manifest with the seed, versions, tolerances and hashes.
The pillar inputs are not stored: the voxelizer rebuilds them, pinned by a hash in the manifest.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path

import numpy as np
from lef_export.onnx_export import TOLERANCES as EXPORT_TOLERANCES

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SEED = 20261214  # validation range (training seeds start at 1_000_000)
FRAMES = 20
SIM = {"beams": 24, "azimuth_steps": 900}  # a sparser sensor than the default 64 x 2000
WEIGHTS = ROOT / "model_src" / "lef_model" / "weights" / "lef.pt"
MODEL = ROOT / "runtime" / "lef_runtime" / "models" / "lef.onnx"
# bounds on lef_sim.parity.output_differences per frame, and why (onnxruntime: the export gate's)
TOLERANCES = {
    "onnxruntime": {**EXPORT_TOLERANCES,
                    "reason": "fp32 kernels of onnxruntime (fused layer norm, GELU, GEMM) reassociate sums; "
                              "near-equal scores may order or cross a threshold differently; the export "
                              "parity gate uses the same bounds"},
    "torch": {"boxes": 1e-4, "headings": 1e-3, "scores": 1e-5, "unmatched_box_score": 0.0,
              "history_features": 1e-4,
              "history_cells_differing": 0,
              "reason": "the same library on the same inputs; only the threading of reductions may differ"},
    "loop": {"boxes": 1e-2, "headings": 5e-2, "scores": 1e-3, "unmatched_box_score": 0.06,
             "history_features": 1e-2,
             "history_cells_differing": 40,
             "reason": "20 frames of the runtime's own state feedback on onnxruntime from raw points: "
                       "each frame's rounding differences enter the next frame's history, so the bounds "
                       "are looser than one frame's (40 cells = 2% of K)"},
}


def to_stored(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Raw points as stored: x, y, z in whole millimetres (int32), intensity in 1/1000 (uint16)."""
    q = np.round(points[:, :4].astype(np.float64) * 1000.0)
    return q[:, :3].astype(np.int32), np.clip(q[:, 3], 0, 65535).astype(np.uint16)


def from_stored(mm: np.ndarray, milli: np.ndarray) -> np.ndarray:
    """(N, 4) float32 points from the stored integers: the exact input of every golden test."""
    return (np.concatenate([mm, milli[:, None]], axis=1).astype(np.float64) / 1000.0).astype(np.float32)


def load_fixture(path: Path = HERE / "sequence.npz") -> dict:
    """Points, poses, timestamps, and each frame's recorded graph inputs (history rebuilt from the
    previous frame's outputs, as the loop feeds it) and reference outputs."""
    from lef_runtime import contract as c

    z = np.load(path)
    n = len(z["timestamps"])
    outputs = [{name: z[f"output.{name}"][i] for name in c.OUTPUT_NAMES} for i in range(n)]
    inputs = []
    for i in range(n):
        if i == 0:
            history = {name: np.zeros_like(z[f"output.{out}"][0]) for out, name in c.STATE_FEEDBACK.items()}
        else:
            history = {name: outputs[i - 1][out] for out, name in c.STATE_FEEDBACK.items()}
        inputs.append({**history, c.PREV_FROM_CUR: z["prev_from_cur"][i], c.DT: z["dt"][i]})
    points = [from_stored(z[f"points_mm_{i:02d}"], z[f"intensity_milli_{i:02d}"]) for i in range(n)]
    return {"points": points, "poses": z["poses"], "timestamps": z["timestamps"], "inputs": inputs,
            "outputs": outputs}


def pillar_hash(arrays: list[dict[str, np.ndarray]]) -> str:
    h = hashlib.sha256()
    for inputs in arrays:
        for name in sorted(inputs):
            h.update(name.encode())
            h.update(np.ascontiguousarray(inputs[name]).tobytes())
    return h.hexdigest()


def file_hash(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def main() -> None:
    import onnxruntime
    import torch
    from lef_model.backend import TorchBackend
    from lef_model.checkpoint import load_checkpoint
    from lef_runtime import contract as c
    from lef_runtime.backend import RecordingBackend
    from lef_runtime.detector import Detector
    from lef_runtime.voxelize import voxelize
    from lef_sim.sim import SimConfig, simulate_sequence

    torch.set_num_threads(2)
    model, _ = load_checkpoint(WEIGHTS)
    frames = simulate_sequence(SEED, FRAMES, SimConfig(**SIM)).frames
    stored = [to_stored(f.points) for f in frames]
    points = [from_stored(mm, milli) for mm, milli in stored]

    backend = RecordingBackend(TorchBackend(model))
    detector = Detector(backend)
    for f, pts in zip(frames, points, strict=True):
        detector.step(pts, f.pose, f.timestamp)

    arrays = {"timestamps": np.array([f.timestamp for f in frames]),
              "poses": np.stack([f.pose for f in frames])}
    for i, (mm, milli) in enumerate(stored):
        arrays[f"points_mm_{i:02d}"], arrays[f"intensity_milli_{i:02d}"] = mm, milli
    for name in (c.PREV_FROM_CUR, c.DT):
        arrays[name] = np.stack([x[name] for x in backend.inputs])
    for i in range(1, FRAMES):  # the history inputs are not stored: each is the previous frame's output
        for out, name in c.STATE_FEEDBACK.items():
            if not np.array_equal(backend.inputs[i][name], backend.outputs[i - 1][out]):
                raise RuntimeError(f"frame {i}: the loop did not feed the previous state back (a reset?)")
    for name in c.OUTPUT_NAMES:
        arrays[f"output.{name}"] = np.stack([x[name] for x in backend.outputs])
    fixture = HERE / "sequence.npz"
    np.savez_compressed(fixture, **arrays)

    grid = model.cfg.grid
    pillars = [voxelize(p, grid).as_inputs() for p in points]
    manifest = {
        "made_by": "python golden/make_golden.py",
        "seed": SEED, "frames": FRAMES, "sim": SIM,
        "weights": {"path": str(WEIGHTS.relative_to(ROOT)), "sha256": file_hash(WEIGHTS)},
        "model": {"path": str(MODEL.relative_to(ROOT)), "sha256": file_hash(MODEL)},
        "fixture": {"path": str(fixture.relative_to(ROOT)), "sha256": file_hash(fixture)},
        "pillar_inputs_sha256": pillar_hash(pillars),
        "tolerances": TOLERANCES,
        "versions": {"python": platform.python_version(), "numpy": np.__version__, "torch": torch.__version__,
                     "onnxruntime": onnxruntime.__version__},
        "contract_version": c.CONTRACT_VERSION,
    }
    (HERE / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"wrote {fixture} ({fixture.stat().st_size / 1e6:.1f} MB) and manifest.json", file=sys.stderr)


if __name__ == "__main__":
    main()
