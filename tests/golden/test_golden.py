"""Golden parity: the shipped ONNX file, the PyTorch reference and the runtime loop reproduce the fixtures."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from lef_runtime import contract as c
from lef_runtime.backend import OnnxBackend, RecordingBackend
from lef_runtime.detector import Detector
from lef_runtime.voxelize import voxelize
from lef_sim.parity import output_differences

GOLDEN = Path(__file__).resolve().parents[2] / "golden"
sys.path.insert(0, str(GOLDEN))
from make_golden import MODEL, WEIGHTS, load_fixture, pillar_hash  # noqa: E402

MANIFEST = json.loads((GOLDEN / "manifest.json").read_text())


@pytest.fixture(scope="module")
def fixture() -> dict:
    return load_fixture()


@pytest.fixture(scope="module")
def pillars(fixture) -> list[dict[str, np.ndarray]]:
    grid = OnnxBackend(MODEL).metadata.grid
    return [voxelize(p, grid).as_inputs() for p in fixture["points"]]


def _compare(got: dict, want: dict, tolerances: dict, where: str) -> None:
    for name, diff in output_differences(got, want).items():
        assert diff <= tolerances[name], f"{where} {name}: {diff:.3g} > {tolerances[name]}"
    overflow = [int(out[c.DIFFUSION_OVERFLOW][0]) for out in (got, want)]  # cells the capacity cut
    assert overflow[0] == overflow[1], f"{where} diffusion overflow: {overflow[0]} against {overflow[1]}"


def test_fixture_files_match_the_manifest_hashes(pillars):
    """The shipped model, weights, fixture and the voxelizer's output are those the manifest pins."""
    root = GOLDEN.parent
    for key in ("model", "weights", "fixture"):
        entry = MANIFEST[key]
        assert hashlib.sha256((root / entry["path"]).read_bytes()).hexdigest() == entry["sha256"], key
    assert pillar_hash(pillars) == MANIFEST["pillar_inputs_sha256"], "the voxelizer's output changed"


def test_onnxruntime_reproduces_the_reference_frame_by_frame(fixture, pillars):
    """onnxruntime on each frame's recorded inputs gives the recorded PyTorch outputs. On one thread, as the
    sequence test below runs and says why: on two, a near-tie can flip with the order of the diffusion's
    sums (it did once, on a loaded machine)."""
    backend = OnnxBackend(MODEL, threads=1)
    for i, (inputs, want) in enumerate(zip(fixture["inputs"], fixture["outputs"], strict=True)):
        got = backend.step({**pillars[i], **inputs})
        _compare(got, want, MANIFEST["tolerances"]["onnxruntime"], f"frame {i}")


def test_pytorch_reference_reproduces_the_fixture(fixture, pillars):
    """The torch model of the shipped weights still gives the recorded outputs (catches model-code drift)."""
    pytest.importorskip("torch")
    from lef_model.backend import TorchBackend
    from lef_model.checkpoint import load_checkpoint

    backend = TorchBackend(load_checkpoint(WEIGHTS)[0])
    for i, (inputs, want) in enumerate(zip(fixture["inputs"], fixture["outputs"], strict=True)):
        _compare(backend.step({**pillars[i], **inputs}), want, MANIFEST["tolerances"]["torch"], f"frame {i}")


def test_runtime_loop_from_raw_points_reproduces_the_whole_sequence(fixture):
    """Detector on onnxruntime, from raw points and feeding back its own state, reproduces every frame's
    graph outputs and the final state of the reference run.

    On one intra-op thread, where onnxruntime gives bitwise the same outputs every run. On two,
    onnxruntime 1.32's ScatterND with reduction "add" (the diffusion's blend, `Diffusion.forward`) splits
    its updates over the threads, so the order of a cell's sums, and the outputs' last bits, change from
    run to run; twenty frames of state feedback can carry such a difference across a near-tie (history
    features 0.0399 off at frame 4, once in CI). docs/reliability.md has the measurement."""

    backend = RecordingBackend(OnnxBackend(MODEL, threads=1), copy=False)
    detector = Detector(backend)
    for i, (pts, pose, t) in enumerate(zip(fixture["points"], fixture["poses"], fixture["timestamps"],
                                           strict=True)):
        det = detector.step(pts, pose, float(t))
        assert det.diagnostics.reset == (i == 0), det.diagnostics.reset_reason
        _compare(backend.outputs[-1], fixture["outputs"][i], MANIFEST["tolerances"]["loop"], f"frame {i}")
    final = {out: detector.state.history[name] for out, name in c.STATE_FEEDBACK.items()}
    diff = output_differences({**fixture["outputs"][-1], **final}, fixture["outputs"][-1])
    assert diff["history_features"] <= MANIFEST["tolerances"]["loop"]["history_features"]
    assert diff["history_cells_differing"] <= MANIFEST["tolerances"]["loop"]["history_cells_differing"]


def test_shipped_model_on_one_thread_is_bitwise_reproducible(fixture):
    """Two Detectors on one onnxruntime thread give bitwise the same boxes, scores, labels and state over
    the golden sequence: the way to replay a log exactly (see the loop test above for two threads)."""

    runs = []
    for _ in range(2):
        detector = Detector(MODEL, threads=1)
        sequence = zip(fixture["points"], fixture["poses"], fixture["timestamps"], strict=True)
        frames = [detector.step(pts, pose, float(t)) for pts, pose, t in sequence]
        assert sum(len(d.boxes) for d in frames) > 0
        runs.append(([(d.boxes.tobytes(), d.scores.tobytes(), d.labels.tobytes()) for d in frames],
                     {name: value.tobytes() for name, value in detector.state.history.items()}))
    assert runs[0] == runs[1]


def test_shipped_model_metadata_matches_the_contract():
    """The bundled file's metadata parses, speaks this contract, and names the graph's inputs and outputs."""
    proto = onnx.load(str(MODEL), load_external_data=False)
    props = {p.key: p.value for p in proto.metadata_props}
    meta = c.ModelMetadata.from_props(props)
    assert meta.contract_version == c.CONTRACT_VERSION == MANIFEST["contract_version"]
    assert [i.name for i in proto.graph.input] == list(c.INPUT_NAMES)
    assert [o.name for o in proto.graph.output] == list(c.OUTPUT_NAMES)
    assert meta.grid.class_names == c.CLASS_NAMES
    assert OnnxBackend(MODEL).metadata == meta
