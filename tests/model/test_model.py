"""The PyTorch reference: contract outputs, padding invariance, variants, training signal."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from lef_model import LEF
from lef_model.attention import WindowAttentionLayer
from lef_model.losses import detection_loss
from lef_model.targets import build_targets
from lef_runtime import contract as c
from model_fixtures import frame_inputs, random_points, small_config


def _model(cfg, seed: int = 0) -> LEF:
    """A model whose fusion stage and attention geometry are not the identity they start as (their
    zero-initialised layers drawn at random, as after training), so the history and the key moments change
    the outputs and ties are rare."""
    torch.manual_seed(seed)
    model = LEF(cfg).eval()
    geometry = [m.geometry for m in model.modules() if isinstance(m, WindowAttentionLayer) and m.geometry]
    zeros = [*(model.fusion.parameters() if model.fusion is not None else ()),
             *(p for layer in geometry for p in layer.parameters())]
    for p in zeros:
        if not p.any():
            torch.nn.init.normal_(p, std=0.1)
    return model


def _state(out: dict) -> dict[str, np.ndarray]:
    return {inp: out[o].detach().numpy() for o, inp in c.STATE_FEEDBACK.items()}


def test_step_outputs_have_contract_names_shapes_and_dtypes_and_are_deterministic():
    """step() returns exactly the contract outputs with their shapes and dtypes, the same twice."""
    cfg = small_config()
    model = _model(cfg)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(0), 3000))
    with torch.no_grad():
        a, b = model.step(inputs), model.step(inputs)
    specs = cfg.grid.output_specs()
    assert tuple(a) == c.OUTPUT_NAMES
    for name, (shape, dtype) in specs.items():
        assert tuple(a[name].shape) == shape, name
        assert a[name].numpy().dtype == dtype, name
        assert torch.equal(a[name], b[name]), name


def test_step_with_the_regression_on_the_top_m_only_equals_the_dense_forward():
    """The graph runs the box regression on the M selected tokens; the training forward runs it on
    every token. Both give the same contract outputs, with boxes decoded (min_box_score 0: all kept)."""
    cfg = small_config()
    model = _model(cfg)
    model.cfg = replace(cfg, min_box_score=0.0)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(1), 3000))
    with torch.no_grad():
        dense, step = model(inputs), model.step(inputs)
    assert bool(step[c.BOX_VALID].any())
    for name in c.OUTPUT_NAMES:
        assert torch.allclose(dense[name].double(), step[name].double(), atol=1e-5), name


def test_garbage_in_padded_points_pillars_and_history_changes_no_output():
    """NaN and random values in padded point, pillar and history slots leave every output unchanged."""
    cfg = small_config()
    model = _model(cfg)
    rng = np.random.default_rng(1)
    first = frame_inputs(cfg, random_points(rng, 2000))
    with torch.no_grad():
        state = _state(model.step(first))  # an untrained model keeps few tokens: add some
    state[c.HISTORY_VALID][:20] = True
    state[c.HISTORY_COORDS][:20] = rng.integers(0, cfg.grid.rows, (20, 2))
    state[c.HISTORY_COORDS][:20, 0] = np.arange(20)  # distinct cells
    state[c.HISTORY_FEATURES][:20] = rng.normal(size=(20, cfg.d_model))
    clean = frame_inputs(cfg, random_points(rng, 200), state, dt=0.1)
    dirty = {k: v.clone() for k, v in clean.items()}
    pts, n = dirty[c.POINTS], dirty[c.NUM_POINTS]
    slots = torch.arange(pts.shape[1])[None, :] >= n[:, None]
    pts[slots] = float("nan")
    pad = n == 0
    assert pad.any(), "the test needs padded pillars"
    dirty[c.PILLAR_COORDS][pad] = torch.from_numpy(rng.integers(-5, 60, (int(pad.sum()), 2)).astype(np.int32))
    hist_pad = ~dirty[c.HISTORY_VALID]
    dirty[c.HISTORY_FEATURES][hist_pad] = float("nan")
    dirty[c.HISTORY_COORDS][hist_pad] = torch.from_numpy(
        rng.integers(0, cfg.grid.rows, (int(hist_pad.sum()), 2)).astype(np.int32))
    with torch.no_grad():
        a, b = model.step(clean), model.step(dirty)
    for name in c.OUTPUT_NAMES:
        assert torch.equal(a[name], b[name]), name


def test_the_token_set_holds_the_filled_pillars_and_history_cells_only_wherever_the_padding_sits():
    """The graph runs on the n filled pillars, the h history-only cells and one sentinel, not on the P + K
    capacity; empty pillar slots moved in between the filled ones change no output."""
    cfg = small_config()
    model = _model(cfg)
    rng = np.random.default_rng(2)
    first = frame_inputs(cfg, random_points(rng, 2000))
    with torch.no_grad():
        state = _state(model.step(first))
    state[c.HISTORY_VALID][:30] = True
    state[c.HISTORY_COORDS][:30] = np.stack([np.arange(30), np.full(30, 3)], 1)  # distinct cells
    packed = frame_inputs(cfg, random_points(rng, 80), state, dt=0.1)
    n = int((packed[c.NUM_POINTS] > 0).sum())
    assert 0 < n < cfg.grid.max_pillars // 2
    spread = {k: v.clone() for k, v in packed.items()}
    slots = torch.from_numpy(rng.permutation(cfg.grid.max_pillars))  # the filled pillars scattered
    for name in (c.POINTS, c.NUM_POINTS, c.PILLAR_COORDS):
        spread[name] = packed[name][torch.argsort(slots)]
    with torch.no_grad():
        out, step_packed, step_spread = model(packed), model.step(packed), model.step(spread)
    history_only = int(out["token_valid"][n:].sum())
    assert history_only > 0 and out["token_valid"].shape[0] == n + history_only + 1
    assert bool(out["token_valid"][:-1].all()) and not bool(out["token_valid"][-1])
    for name in c.OUTPUT_NAMES:
        assert torch.allclose(step_packed[name].double(), step_spread[name].double(), atol=1e-5), name


def test_the_next_state_holds_observed_cells_only_not_the_cells_only_the_history_covers():
    """History-only cells are fused for one frame and then left out of the next state: with every token
    foreground (threshold 0), the next state is exactly the filled pillars' cells, none of the others."""
    cfg = small_config()
    model = _model(cfg)
    model.cfg = replace(cfg, foreground_threshold=0.0)
    rng = np.random.default_rng(3)
    state = cfg.grid.empty_state()
    state[c.HISTORY_VALID][:30] = True
    state[c.HISTORY_COORDS][:30] = np.stack([np.arange(30), np.full(30, 5)], 1)  # distinct cells
    state[c.HISTORY_FEATURES][:30] = rng.normal(size=(30, cfg.d_model))
    inputs = frame_inputs(cfg, random_points(rng, 40), state, dt=0.1)
    n = int((inputs[c.NUM_POINTS] > 0).sum())
    assert 0 < n < cfg.grid.history_size
    with torch.no_grad():
        out = model(inputs)
    assert int(out["token_valid"][n:].sum()) > 0, "the test needs cells only the history covers"
    keep = out[c.NEXT_HISTORY_VALID]
    cells = {tuple(cell) for cell in out[c.NEXT_HISTORY_COORDS][keep].tolist()}
    pillars = {tuple(cell) for cell in inputs[c.PILLAR_COORDS][inputs[c.NUM_POINTS] > 0].tolist()}
    assert int(keep.sum()) == n and cells == pillars


@pytest.mark.parametrize("fusion,attention", [("late_to_early", "self"), ("late_to_early", "cross"),
                                              ("late_to_early", "mix"), ("none", "self"),
                                              ("early_to_early", "self"), ("late_to_late", "self")])
def test_every_fusion_and_attention_variant_runs_forward_and_backward(fusion, attention):
    """Each variant gives finite outputs and a finite gradient on every parameter it uses."""
    cfg = small_config(fusion, attention=attention)
    model = LEF(cfg).train()
    rng = np.random.default_rng(2)
    feats = 5 if fusion == "early_to_early" else 4
    with torch.no_grad():
        state = _state(model(frame_inputs(cfg, random_points(rng, 2000, features=feats))))
    state[c.HISTORY_VALID][:10] = True
    state[c.HISTORY_COORDS][:10] = np.stack([np.arange(10) + 5, np.arange(10) + 5], 1)
    out = model(frame_inputs(cfg, random_points(rng, 2000, features=feats), state, dt=0.1))
    boxes = torch.tensor([[0.0, 0.0, 0.8, 4.0, 2.0, 1.6, 0.3]])
    targets = build_targets(cfg.grid, out["token_coords"], out["token_valid"], boxes, torch.tensor([0]), 0.32)
    loss = detection_loss(out, targets, cfg.grid)["loss"]
    loss.backward()
    assert torch.isfinite(loss)
    grads = [p.grad for p in model.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)


def test_a_few_optimisation_steps_on_one_sample_lower_the_loss():
    """AdamW on one fixed two-frame sample reduces the detection loss."""
    cfg = small_config()
    torch.manual_seed(0)
    model = LEF(cfg).train()
    rng = np.random.default_rng(3)
    box = np.array([[1.0, -0.5, 0.8, 4.2, 1.9, 1.6, 0.4]], np.float32)
    pts = random_points(rng, 1500)
    car = np.concatenate([rng.uniform(-1.0, 3.0, (400, 1)), rng.uniform(-1.4, 0.4, (400, 1)),
                          rng.uniform(0.0, 1.6, (400, 1)), np.full((400, 1), 0.6)], 1).astype(np.float32)
    inputs = frame_inputs(cfg, np.concatenate([pts, car]))
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(12):
        out = model(inputs)
        targets = build_targets(cfg.grid, out["token_coords"], out["token_valid"], torch.from_numpy(box),
                                torch.tensor([0]), 0.32)
        loss = detection_loss(out, targets, cfg.grid)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.7 * losses[0], losses


@pytest.mark.slow
def test_paper_config_builds_and_runs_a_forward_pass():
    """The paper-scale config (164 m square, 0.32 m pillars, d = 128) runs a frame with finite outputs."""
    from lef_model import paper_config

    cfg = paper_config()
    model = LEF(cfg).eval()
    assert cfg.grid.rows == cfg.grid.cols == 512 and cfg.d_model == 128 and cfg.window == 10
    with torch.no_grad():
        out = model.step(frame_inputs(cfg, random_points(np.random.default_rng(4), 60000, extent=80.0)))
    assert out[c.NEXT_HISTORY_FEATURES].shape == (cfg.grid.history_size, 128)
    assert all(torch.isfinite(v.float()).all() for v in out.values())


def _pillar_features_as_documented(net, points, num_points, coords):
    """PillarFeatureNet written feature by feature: linear(z, i, extras, offsets to mean and centre)."""
    g = net.grid
    valid = torch.arange(points.shape[1])[None, :] < num_points[:, None]
    pts = torch.where(valid[..., None], points, torch.zeros_like(points))
    mean = pts[..., :3].sum(dim=1) / num_points.clamp(min=1).to(pts.dtype)[:, None]
    centre = torch.stack([g.x_min + (coords[:, 1].to(pts.dtype) + 0.5) * g.voxel_size,
                          g.y_min + (coords[:, 0].to(pts.dtype) + 0.5) * g.voxel_size], dim=1)
    scaled = torch.cat([pts[..., 2:3], pts[..., 3:4] / g.intensity_scale, pts[..., 4:]], dim=-1)
    feats = torch.cat([scaled, pts[..., :3] - mean[:, None], pts[..., :2] - centre[:, None]], dim=-1)
    x = net.linear(feats) + (valid[..., None].to(pts.dtype) - 1.0) * 1e4
    return net.norm(x.amax(dim=1)) * (num_points[:, None] > 0).to(x.dtype)


@pytest.mark.parametrize("fusion", ["late_to_early", "early_to_early"])
def test_pillar_net_equals_its_feature_by_feature_definition(fusion):
    """The factored pillar net (per-point product + per-pillar constant) is the documented linear layer,
    on the filled pillars it is given, whatever their padded slots hold (NaN here)."""
    from dataclasses import replace

    from lef_model.config import variant_config
    from lef_model.pillar_net import PillarFeatureNet
    from lef_runtime.voxelize import voxelize

    cfg = variant_config(fusion, small_config())
    grid = replace(cfg.grid, intensity_scale=255.0)
    torch.manual_seed(1)
    net = PillarFeatureNet(grid, 16)
    rng = np.random.default_rng(3)
    pts = random_points(rng, 4000)
    extra = rng.uniform(0, 0.3, (len(pts), len(grid.point_features) - pts.shape[1]))
    pts = np.c_[pts, extra].astype(np.float32)
    v = voxelize(pts, grid)
    kept = np.flatnonzero(v.num_points > 0)
    points = torch.from_numpy(v.points)
    points[torch.arange(points.shape[1])[None, :] >= torch.from_numpy(v.num_points)[:, None]] = float("nan")
    num, coords = torch.from_numpy(v.num_points[kept]).long(), torch.from_numpy(v.coords[kept]).long()
    with torch.no_grad():
        got = net(points, torch.from_numpy(kept), num, coords)
        want = _pillar_features_as_documented(net, points[kept], num, coords)
    assert (v.num_points > 1).sum() > 10 and want.abs().max() > 0.5
    torch.testing.assert_close(got, want, atol=5e-5, rtol=1e-5)


def test_an_untrained_fusion_stage_is_the_identity_so_lef_can_start_from_single_frame_weights():
    """The fusion stage's residual branches start at zero: with a history present it returns the current
    features unchanged, and LEF built on a single-frame model's weights gives that model's outputs."""
    cfg = small_config()
    torch.manual_seed(0)
    single = LEF(small_config("none")).eval()
    lef = LEF(cfg).eval()
    lef.load_state_dict(single.state_dict(), strict=False)
    rng = np.random.default_rng(4)
    inputs = frame_inputs(cfg, random_points(rng, 2000))
    with torch.no_grad():
        a, b = single.step(inputs), lef.step(inputs)
    for name in c.OUTPUT_NAMES:
        assert torch.allclose(a[name].float(), b[name].float(), atol=1e-6), name
    x = torch.randn(40, cfg.d_model)
    history = torch.randn(cfg.grid.history_size, cfg.d_model)
    hist_index = torch.randint(0, cfg.grid.history_size + 1, (40,))
    with torch.no_grad():
        fused, has = lef.fusion.join(x, history, hist_index, torch.tensor([0.1]))
    assert has.any() and torch.equal(fused, x)


def test_attention_geometry_starts_at_zero_so_a_model_trained_without_it_starts_as_it_was():
    """A model with the key moments, built on the weights of one without (and a stored config from before
    the option, which reads as without), gives that model's outputs until it trains."""
    from lef_model.config import ModelConfig

    torch.manual_seed(0)
    before = LEF(small_config(attention_geometry=False)).eval()
    after = LEF(small_config()).eval()
    assert after.cfg.attention_geometry
    missing = after.load_state_dict(before.state_dict(), strict=False).missing_keys
    assert missing and all(".geometry." in k for k in missing)
    inputs = frame_inputs(after.cfg, random_points(np.random.default_rng(5), 2000))
    with torch.no_grad():
        a, b = before.step(inputs), after.step(inputs)
    for name in c.OUTPUT_NAMES:
        assert torch.allclose(a[name].float(), b[name].float(), atol=1e-6), name
    stored = small_config().to_dict()
    del stored["attention_geometry"]
    assert not ModelConfig.from_dict(stored).attention_geometry


def test_local_conv_starts_as_the_identity_and_an_old_config_reads_as_without_it():
    """The stride-4 depthwise convolution's pointwise layer starts at zero: a model with it, on the weights
    of one without, gives that model's outputs; a stored config from before the option reads as 0 (off)."""
    from lef_model.config import ModelConfig

    torch.manual_seed(0)
    before = LEF(small_config()).eval()
    after = LEF(small_config(local_conv=5)).eval()
    missing = after.load_state_dict(before.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("backbone.local.") for k in missing)
    inputs = frame_inputs(after.cfg, random_points(np.random.default_rng(6), 2000))
    with torch.no_grad():
        a, b = before.step(inputs), after.step(inputs)
    for name in c.OUTPUT_NAMES:
        assert torch.equal(a[name], b[name]), name
    stored = small_config(local_conv=5).to_dict()
    del stored["local_conv"]
    assert ModelConfig.from_dict(stored).local_conv == 0
    with pytest.raises(ValueError, match="odd"):
        small_config(local_conv=4)


def test_local_conv_reads_the_neighbours_within_its_kernel_and_no_farther():
    """A token's output changes when a token within k // 2 cells of it moves, and not when one beyond
    that moves; the absent cells count as zero features."""
    from lef_model.backbone import Level, LocalConv

    torch.manual_seed(1)
    cfg = small_config(local_conv=3)
    conv = LocalConv(16, 3).eval()
    torch.nn.init.normal_(conv.proj.weight, std=0.3)
    x = torch.randn(4, 16)

    def out(coords):
        level = Level(torch.tensor(coords), torch.tensor([True, True, True, False]), (8, 8), cfg)
        with torch.no_grad():
            return conv(x, level)

    base = out([[3, 3], [3, 4], [7, 7], [0, 0]])
    far_moved = out([[3, 3], [3, 4], [7, 6], [0, 0]])  # the third token stays beyond reach of the first
    near_moved = out([[3, 3], [4, 4], [7, 7], [0, 0]])  # the second token moves, still within reach
    assert torch.equal(base[0], far_moved[0])
    assert not torch.allclose(base[0], near_moved[0])
    assert torch.equal(base[3], torch.zeros(16))  # the invalid token stays zero


def test_upsample_position_starts_as_the_identity_and_an_old_config_reads_as_without_it():
    """The top-down joins' place embeddings start at zero: a model with them, on the weights of one
    without, gives that model's outputs; a stored config from before the option reads as off."""
    from lef_model.config import ModelConfig

    torch.manual_seed(0)
    before = LEF(small_config(upsample_position=False)).eval()
    after = LEF(small_config(upsample_position=True)).eval()
    missing = after.load_state_dict(before.state_dict(), strict=False).missing_keys
    assert sorted(missing) == [f"backbone.up.{i}.position" for i in range(3)]
    inputs = frame_inputs(after.cfg, random_points(np.random.default_rng(7), 2000))
    with torch.no_grad():
        a, b = before.step(inputs), after.step(inputs)
    for name in c.OUTPUT_NAMES:
        assert torch.equal(a[name], b[name]), name
    stored = small_config().to_dict()
    del stored["upsample_position"]
    assert not ModelConfig.from_dict(stored).upsample_position


def test_upsample_position_tells_apart_the_children_of_one_parent():
    """Two fine tokens with the same features under the same coarse parent get the same output from the
    pointwise join, and different ones once the join knows each child's place in the 2 x 2 cell."""
    from lef_model.backbone import Level, Upsample

    cfg = small_config()
    fine = Level(torch.tensor([[4, 4], [4, 5], [0, 0]]), torch.tensor([True, True, False]), (8, 8), cfg)
    coarse = Level(torch.tensor([[2, 2], [0, 0]]), torch.tensor([True, False]), (4, 4), cfg)
    fine_x = torch.ones(3, 16)
    coarse_x = torch.randn(2, 16, generator=torch.Generator().manual_seed(2))
    torch.manual_seed(3)
    join = Upsample(16, position=True).eval()
    with torch.no_grad():
        same = join(fine_x, coarse_x, fine, coarse)
        torch.nn.init.normal_(join.position, std=0.5)
        apart = join(fine_x, coarse_x, fine, coarse)
    assert torch.equal(same[0], same[1])
    assert not torch.allclose(apart[0], apart[1])
    assert torch.equal(apart[2], torch.zeros(16))  # the invalid token stays zero


def test_an_old_config_reads_as_the_sincos_heading_and_the_axis_head_adds_only_the_direction_logit():
    """A stored config from before the heading option reads as "sincos" (8 regression outputs, the first
    models'); the axis head regresses 9 columns, and a sincos model's weights load into it all but the
    separate direction layer."""
    from lef_model.config import ModelConfig

    stored = small_config().to_dict()
    del stored["heading"]
    old = ModelConfig.from_dict(stored)
    assert old.heading == "sincos"
    torch.manual_seed(0)
    sincos, axis = LEF(old).eval(), LEF(small_config(heading="axis")).eval()
    x = torch.randn(5, sincos.cfg.d_model)
    assert sincos.heads.regress(x).shape == (5, 8)
    assert axis.heads.regress(x).shape == (5, 9)
    missing = axis.load_state_dict(sincos.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("heads.direction.") for k in missing)
    with pytest.raises(ValueError, match="heading"):
        small_config(heading="euler")


def _full_and_restricted_fusion(cfg, inputs_of) -> dict:
    """The fusion stage's output and its join's (output, has-history) for one frame, from a model with the
    full fusion layer ("full") and the same weights with fusion_history_sets ("restricted").
    inputs_of(full) makes the frame's inputs."""
    full = _model(cfg)
    restricted = LEF(replace(cfg, fusion_history_sets=True)).eval()
    restricted.load_state_dict(full.state_dict())
    seen = {}
    with torch.no_grad():
        inputs = inputs_of(full)
        for name, model in (("full", full), ("restricted", restricted)):
            hooks = [model.fusion.register_forward_hook(lambda m, a, out, n=name: seen.__setitem__(n, out)),
                     model.fusion.join.register_forward_hook(
                         lambda m, a, out, n=name: seen.__setitem__(n + "_join", out))]
            model(inputs)
            for hook in hooks:
                hook.remove()
    return seen


def test_fusion_on_the_history_sets_alone_changes_only_the_sets_without_history():
    """With fusion_history_sets, every token that holds history (and every other token of its attention
    set) gets the full fusion layer's output, and the tokens of the other sets keep the join's output."""
    cfg = small_config()
    rng = np.random.default_rng(5)

    def with_history(full):
        state = _state(full(frame_inputs(cfg, random_points(rng, 3000))))
        state[c.HISTORY_VALID][:30] = True  # history in one corner of the grid (column 3, rows 0-29)
        state[c.HISTORY_COORDS][:30] = np.stack([np.arange(30), np.full(30, 3)], 1)
        state[c.HISTORY_FEATURES][:30] = rng.normal(size=(30, cfg.d_model))
        return frame_inputs(cfg, random_points(rng, 3000), state, np.eye(4), 0.1)

    seen = _full_and_restricted_fusion(cfg, with_history)
    joined, has = seen["restricted_join"]
    assert has.sum() > 10  # the history reached tokens
    as_full = (seen["restricted"] - seen["full"]).abs().amax(dim=1) < 1e-5
    as_join = (seen["restricted"] - joined).abs().amax(dim=1) < 1e-6
    assert as_full[has].all() and (as_full | as_join).all()
    assert (~as_full).sum() > 0  # some sets hold no history, and the layer left them alone


def test_fusion_on_the_history_sets_runs_on_every_set_at_a_cold_start():
    """A frame with no history token at all gets the full fusion layer on every set."""
    cfg = small_config()
    seen = _full_and_restricted_fusion(
        cfg, lambda full: frame_inputs(cfg, random_points(np.random.default_rng(6), 3000)))
    joined, has = seen["restricted_join"]
    assert not has.any()
    assert (seen["full"] - joined).abs().amax() > 1e-3  # the layer changes the tokens
    assert (seen["restricted"] - seen["full"]).abs().amax() < 1e-5
