"""OnnxBackend: opens real contract ONNX files, refuses bad ones clearly, checks every step input."""

from __future__ import annotations

import numpy as np
import pytest
from lef_runtime.backend import OnnxBackend
from lef_runtime.contract import CONTRACT_VERSION, INPUT_NAMES, OUTPUT_NAMES, POINTS, Grid, ModelMetadata
from lef_runtime.errors import ContractVersionError, GraphSpecError, InputError, ModelError, ModelLoadError
from lef_runtime.voxelize import graph_inputs, voxelize
from tiny_model import TINY_GRID, expected_outputs, write_model


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return write_model(tmp_path_factory.mktemp("model") / "tiny.onnx")


@pytest.fixture(scope="module")
def backend(model_path):
    return OnnxBackend(model_path)


def frame_inputs(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    points = np.c_[rng.uniform(-6, 6, (80, 2)), np.full(80, 0.5), rng.uniform(0, 1, 80)].astype(np.float32)
    inputs = graph_inputs(TINY_GRID, voxelize(points, TINY_GRID), dt=0.1)
    inputs["history_features"] = rng.normal(size=inputs["history_features"].shape).astype(np.float32)
    inputs["history_valid"] = rng.uniform(size=16) < 0.5
    return inputs


def test_backend_reads_the_grid_and_metadata_the_file_carries(backend):
    """The metadata read back from a real session equals what was written into metadata_props."""
    assert backend.metadata == ModelMetadata(TINY_GRID)
    assert backend.metadata.grid.rows == 16 and backend.metadata.grid.max_boxes == 8


def test_session_uses_the_requested_threads_and_full_optimisation(model_path):
    """threads sets intra-op threads (default 2), inter-op is 1, graph optimisation is ORT_ENABLE_ALL."""
    import onnxruntime as ort

    default, three = OnnxBackend(model_path), OnnxBackend(model_path, threads=3)
    options = default.session.get_session_options()
    assert options.intra_op_num_threads == 2 and options.inter_op_num_threads == 1
    assert options.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert three.session.get_session_options().intra_op_num_threads == 3


def test_idle_threads_sleep_unless_spin_is_asked_for_and_the_outputs_do_not_change(model_path):
    """spin sets onnxruntime's allow_spinning (default off); both sessions give bitwise the same outputs."""
    key = "session.intra_op.allow_spinning"
    sleeping, spinning = OnnxBackend(model_path), OnnxBackend(model_path, spin=True)
    assert sleeping.session.get_session_options().get_session_config_entry(key) == "0"
    assert spinning.session.get_session_options().get_session_config_entry(key) == "1"
    inputs = frame_inputs(3)
    for name, value in sleeping.step(inputs).items():
        np.testing.assert_array_equal(spinning.step(inputs)[name], value, err_msg=name)


def test_step_returns_every_contract_output_computed_by_the_graph(backend):
    """step() returns the outputs by contract name, equal to the tiny graph's known function."""
    inputs = frame_inputs()
    outputs = backend.step(inputs)
    assert tuple(outputs) == OUTPUT_NAMES
    for name, value in expected_outputs(inputs).items():
        np.testing.assert_array_equal(outputs[name], value, err_msg=name)


def test_missing_file_is_refused_naming_the_path(tmp_path):
    """A path with no file raises ModelLoadError that names the path."""
    path = tmp_path / "absent.onnx"
    with pytest.raises(ModelLoadError, match="absent.onnx.*no such file"):
        OnnxBackend(path)


@pytest.mark.parametrize("damage", ["truncated", "garbage"])
def test_unreadable_file_is_refused_with_path_and_reason(model_path, tmp_path, damage):
    """A truncated or corrupted file raises ModelLoadError naming the path and onnxruntime's reason."""
    data = model_path.read_bytes()
    bad = tmp_path / f"{damage}.onnx"
    bad.write_bytes(data[: len(data) // 2] if damage == "truncated" else b"\x13\x37not onnx" * 64)
    with pytest.raises(ModelLoadError, match=rf"{damage}.onnx: onnxruntime cannot read it \(\w+"):
        OnnxBackend(bad)


def test_other_contract_version_is_refused_naming_both_versions(tmp_path):
    """A file of contract version 99 raises ContractVersionError naming 99 and this runtime's version."""
    props = ModelMetadata(TINY_GRID, contract_version="99").to_props()
    path = write_model(tmp_path / "v99.onnx", props=props)
    with pytest.raises(ContractVersionError, match=rf"'99'.*version '{CONTRACT_VERSION}'") as caught:
        OnnxBackend(path)
    assert caught.value.model_version == "99" and caught.value.runtime_version == CONTRACT_VERSION


@pytest.mark.parametrize("key", ["lef.contract_version", "lef.grid", "lef.score_threshold",
                                 "lef.foreground_threshold"])
def test_missing_metadata_key_is_refused_naming_the_key(tmp_path, key):
    """A file lacking a required metadata key raises ModelLoadError naming that key."""
    props = ModelMetadata(TINY_GRID).to_props()
    del props[key]
    path = write_model(tmp_path / "nokey.onnx", props=props)
    with pytest.raises(ModelLoadError, match=rf"nokey.onnx.*'{key}' is missing"):
        OnnxBackend(path)


def test_invalid_metadata_value_is_refused(tmp_path):
    """A grid entry that is not JSON raises ModelLoadError saying the metadata value is invalid."""
    props = {**ModelMetadata(TINY_GRID).to_props(), "lef.grid": "{not json"}
    with pytest.raises(ModelLoadError, match="invalid value"):
        OnnxBackend(write_model(tmp_path / "badgrid.onnx", props=props))


@pytest.mark.parametrize(("specs", "message"), [
    ({POINTS: ((64, 5, 4), np.float32)}, "'points' input dimension 1: expected 4, got 5"),
    ({POINTS: ((64, 4), np.float32)}, "'points' input rank: expected 3"),
    ({POINTS: (("P", 4, 4), np.float32)}, "'points' input dimension 0: expected 64, got 'P'"),
    ({"prev_from_cur": ((4, 4), np.float64)}, "'prev_from_cur' input dtype: expected float32, got float64"),
])
def test_graph_input_that_differs_from_the_metadata_is_refused(tmp_path, specs, message):
    """A declared input shape, rank or dtype off the grid spec raises GraphSpecError saying which and how."""
    path = write_model(tmp_path / "shape.onnx", input_specs=specs)
    with pytest.raises(GraphSpecError, match=message):
        OnnxBackend(path)


def test_graph_whose_capacities_disagree_with_its_metadata_is_refused(tmp_path):
    """A graph built for M=8 whose metadata claims M=16 is refused, naming the boxes output."""
    claimed = Grid(**{**TINY_GRID.to_dict(), "max_boxes": 16})
    path = write_model(tmp_path / "m16.onnx", props=ModelMetadata(claimed).to_props())
    with pytest.raises(GraphSpecError, match="'boxes' output dimension 0: expected 16, got 8"):
        OnnxBackend(path)


def test_graph_errors_are_model_errors():
    """Every refusal of a model file can be caught as ModelError."""
    assert issubclass(GraphSpecError, ModelError) and issubclass(ModelLoadError, ModelError)
    assert issubclass(ContractVersionError, ModelError)


@pytest.mark.parametrize(("change", "message"), [
    (lambda x: x.update(points=x["points"][:, :3]), r"points dimension 1: expected 4, got 3"),
    (lambda x: x.update(num_points=x["num_points"].astype(np.int64)), "num_points dtype: expected int32"),
    (lambda x: x.update(dt=np.array(0.1, np.float32)), r"dt rank: expected 1"),
    (lambda x: x.update(history_valid=[True] * 16), "history_valid: expected a numpy array, got list"),
    (lambda x: x.pop("pillar_coords"), "pillar_coords: expected an array of shape .*got nothing"),
    (lambda x: x.update(extra=np.zeros(1)), "extra: expected one of the graph inputs"),
])
def test_step_refuses_an_input_off_the_contract_before_running(backend, change, message):
    """A step input with a wrong shape, dtype or type, missing or unknown raises InputError naming it."""
    inputs = frame_inputs()
    change(inputs)
    with pytest.raises(InputError, match=message):
        backend.step(inputs)


def test_input_names_match_the_contract(backend):
    """The session's graph inputs are exactly the contract's, in order."""
    assert tuple(node.name for node in backend.session.get_inputs()) == INPUT_NAMES
