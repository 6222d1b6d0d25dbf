"""Export: the ONNX file is checked, describes itself, and matches the PyTorch reference."""

from __future__ import annotations

import onnx
import pytest
from lef_export.seal import seal
from lef_runtime import contract as c
from lef_runtime.backend import OnnxBackend
from lef_runtime.errors import ContractVersionError


def test_exported_file_passes_the_checker_and_carries_the_contract_metadata(small_model, tmp_path):
    """A fresh export: onnx.checker accepts the file; its metadata names the contract version, grid and
    capacities."""
    from lef_export import export_model

    path = tmp_path / "small.onnx"
    export_model(small_model, path, parity_count=1)
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto, full_check=True)
    assert proto.opset_import[0].version >= 17
    props = {p.key: p.value for p in proto.metadata_props}
    meta = c.ModelMetadata.from_props(props)
    assert meta.contract_version == c.CONTRACT_VERSION
    assert meta.grid == small_model.cfg.grid
    assert props["lef.inputs"] == ",".join(c.INPUT_NAMES)
    assert [i.name for i in proto.graph.input] == list(c.INPUT_NAMES)
    assert [o.name for o in proto.graph.output] == list(c.OUTPUT_NAMES)
    assert props["lef.git_revision"]


def test_onnxruntime_reproduces_torch_with_the_state_fed_back(small_onnx, small_model):
    """Frame by frame over a simulated sequence, onnxruntime on the committed tests/fixtures/small.onnx
    matches torch on the current `small_model` within the export tolerances: the fixture the torch-free
    tests use is still the export of the current model code (else: tests/fixtures/make_small_onnx.py)."""
    from lef_export.onnx_export import check_parity, parity_frames

    parity = check_parity(small_model, small_onnx, parity_frames(small_model, 4, seed=5))
    assert parity.frames == 4
    assert parity.failures() == [], parity.max_abs


def test_a_model_with_another_contract_version_is_refused_naming_both(small_onnx, tmp_path):
    """The runtime refuses a file whose contract version it does not speak, and says both versions."""
    proto = onnx.load(str(small_onnx))
    for prop in proto.metadata_props:
        if prop.key == "lef.contract_version":
            prop.value = "99"
    bad = tmp_path / "v99.onnx"
    onnx.save(proto, str(bad))
    seal(bad)  # a well-formed file of another version, not a corrupted one
    with pytest.raises(ContractVersionError) as err:
        OnnxBackend(bad)
    assert "'99'" in str(err.value) and repr(c.CONTRACT_VERSION) in str(err.value)


def test_a_flipped_byte_anywhere_in_the_file_is_caught_by_the_checksum(small_onnx, tmp_path):
    """The sealed file loads; the same file with one weight byte inverted is refused as corrupted."""
    from lef_runtime.errors import ModelLoadError

    data = bytearray(small_onnx.read_bytes())
    assert OnnxBackend(small_onnx).metadata.grid.max_pillars > 0
    proto = onnx.load(str(small_onnx))
    raw = max((i.raw_data for i in proto.graph.initializer), key=len)
    data[bytes(data).find(raw) + len(raw) // 2] ^= 0xFF
    bad = tmp_path / "flipped.onnx"
    bad.write_bytes(bytes(data))
    with pytest.raises(ModelLoadError, match="corrupted"):
        OnnxBackend(bad)


@pytest.mark.slow
def test_export_refuses_to_write_when_parity_fails(small_model, tmp_path, monkeypatch):
    """With a zero tolerance on a float output that differs by rounding, no file is written."""
    import lef_export.onnx_export as ox

    monkeypatch.setitem(ox.TOLERANCES, c.BOXES, -1.0)  # nothing can pass
    out = tmp_path / "m.onnx"
    with pytest.raises(ox.ExportError, match="not writing") as failed:
        ox.export_model(small_model, out, parity_count=1)
    assert not out.exists()
    assert c.BOXES in str(failed.value)  # the message names the output that failed


def test_lef_annotate_writes_the_eval_summary_and_the_file_still_loads(small_onnx, tmp_path):
    """The summary of a `lef eval -o` file joins lef.training; the checksum is resealed so it loads."""
    import json
    import shutil
    from pathlib import Path

    from lef_tools.cli import main

    model = tmp_path / "m.onnx"
    shutil.copy(small_onnx, model)
    results = Path(__file__).resolve().parents[2] / "results" / "eval_lef.json"
    assert main(["annotate", "--model", str(model), "--eval", str(results), "--name", "sim"]) == 0
    training = json.loads({p.key: p.value for p in onnx.load(str(model)).metadata_props}["lef.training"])
    want = json.loads(results.read_text())["results"]["classes"]["vehicle"]["LEVEL_1"]["ap_3d"]
    assert training["metrics_sim"]["vehicle"]["LEVEL_1"]["ap_3d"] == pytest.approx(want, abs=1e-4)
    assert OnnxBackend(model).metadata.grid.max_pillars > 0


def test_a_model_with_the_upsample_position_exports_and_matches_torch(tmp_path):
    """The top-down joins' place embeddings (a Mod and a Gather on the cells) export into the one graph,
    and onnxruntime matches torch on them (export's parity gate raises otherwise)."""
    torch = pytest.importorskip("torch")
    from lef_export import export_model
    from lef_model import LEF
    from model_fixtures import small_config

    torch.manual_seed(0)
    model = LEF(small_config(upsample_position=True)).eval()
    for join in model.backbone.up:
        torch.nn.init.normal_(join.position, std=0.3)  # not the zeros they start as
    path = tmp_path / "upsample_position.onnx"
    export_model(model, path, parity_count=2)
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)


def test_a_model_with_the_local_conv_exports_and_matches_torch(tmp_path):
    """The stride-4 depthwise convolution (scatter to the grid, Conv, gather) exports into the one graph,
    and onnxruntime matches torch on it (export's parity gate raises otherwise)."""
    torch = pytest.importorskip("torch")
    from lef_export import export_model
    from lef_model import LEF
    from model_fixtures import small_config

    torch.manual_seed(0)
    model = LEF(small_config(local_conv=5)).eval()
    torch.nn.init.normal_(model.backbone.local.proj.weight, std=0.1)  # not the identity it starts as
    path = tmp_path / "local_conv.onnx"
    export_model(model, path, parity_count=2)
    onnx.checker.check_model(onnx.load(str(path)), full_check=True)
    assert OnnxBackend(path).metadata.grid == model.cfg.grid


@pytest.mark.slow
def test_a_model_with_the_dense_stride_2_head_exports_and_matches_torch(tmp_path):
    """The dense head (children gathered off the stride-1 map, depthwise and pointwise Conv, the heads on
    every coarse cell) exports into the one graph with the same inputs and outputs, and onnxruntime
    matches torch on it, the state fed back (export's parity gate raises otherwise)."""
    torch = pytest.importorskip("torch")
    from lef_export import export_model
    from lef_model import LEF
    from model_fixtures import small_config

    torch.manual_seed(0)
    model = LEF(small_config(diffusion_kernel=0, head_stride=2)).eval()
    for block in model.dense.blocks:
        torch.nn.init.normal_(block.project.weight, std=0.1)  # not the identity they start as
    torch.nn.init.constant_(model.heads.heatmap[-1].bias, 0.5)  # boxes above the threshold
    path = tmp_path / "dense_head.onnx"
    export_model(model, path, parity_count=3)
    proto = onnx.load(str(path))
    onnx.checker.check_model(proto, full_check=True)
    assert [o.name for o in proto.graph.output] == list(c.OUTPUT_NAMES)
    assert {n.op_type for n in proto.graph.node} >= {"Conv"}
