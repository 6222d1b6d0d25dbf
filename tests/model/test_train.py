"""Training: FrameDrop, crops, checkpoints that resume, and torchrun data parallel."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch
from lef_model.checkpoint import load_checkpoint, save_checkpoint
from lef_model.data import SequenceSampler, frame_drop
from lef_model.model import LEF
from lef_model.train import TrainConfig, _as_dict, crop_yaw, learning_rate, train
from lef_runtime import contract as c
from lef_runtime.errors import InputError
from lef_runtime.geometry import relative_pose, transform_boxes, transform_points
from model_fixtures import small_config
from scipy.spatial import cKDTree


def _tiny_train_config(steps: int) -> TrainConfig:
    return TrainConfig(model=small_config(), steps=steps, accumulate=1, warmup=1, frames_per_sequence=6,
                       samples_per_sequence=3, history_window=3, crop=3.2, crop_pillars=128, crop_history=32,
                       crop_coarse=(64, 32, 16), threads=1, checkpoint_every=1)


def test_frame_drop_draws_a_random_number_of_earlier_frames_not_necessarily_adjacent():
    """FrameDrop gives 0..max earlier frames from the window, sorted, ending at the target; lengths vary."""
    rng = np.random.default_rng(0)
    lengths, gaps = set(), set()
    for _ in range(200):
        idx = frame_drop(rng, 10, 3, 6)
        assert idx[-1] == 10 and idx == sorted(set(idx)) and all(4 <= i < 10 for i in idx[:-1])
        lengths.add(len(idx))
        gaps.update(np.diff(idx).tolist())
    assert lengths == {1, 2, 3, 4}
    assert max(gaps) > 1


def test_crop_passes_keep_the_ego_motion_consistent():
    """Shifting both frames by the crop offset conjugates prev_from_cur: crop points map like world points."""
    cfg = small_config()
    sampler = SequenceSampler(1_000_123, 6, cfg)
    centre = (2.0, -1.0)
    passes = sampler.passes([2, 4], centre)
    prev, cur = sampler.frames[2], sampler.frames[4]
    m = passes[1].inputs[c.PREV_FROM_CUR].astype(np.float64)
    p_cur = np.array([1.5, 0.5, 0.0])  # a point in the current vehicle frame
    p_prev = relative_pose(prev.pose, cur.pose)[:3, :3] @ p_cur + relative_pose(prev.pose, cur.pose)[:3, 3]
    shift = np.array([*centre, 0.0])
    got = m[:3, :3] @ (p_cur - shift) + m[:3, 3]
    assert np.allclose(got, p_prev - shift, atol=1e-4)
    assert passes[0].inputs[c.DT][0] == 0.0 and abs(passes[1].inputs[c.DT][0] - 0.2) < 1e-6


def test_training_writes_a_checkpoint_that_carries_its_config_and_resumes(tmp_path):
    """Two steps, then a resumed run to four: the log and the step count continue, the model rebuilds."""
    train(_tiny_train_config(2), tmp_path)
    model, ckpt = load_checkpoint(tmp_path / "last.pt")
    assert ckpt["step"] == 2 and model.cfg == small_config()
    train(_tiny_train_config(4), tmp_path)
    _, ckpt = load_checkpoint(tmp_path / "last.pt")
    assert ckpt["step"] == 4
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    assert all(np.isfinite(r["loss"]) for r in log)
    assert not torch.equal(next(iter(model.state_dict().values())),
                           next(iter(load_checkpoint(tmp_path / "last.pt")[0].state_dict().values())))


@pytest.mark.slow
def test_torchrun_data_parallel_trains_with_two_processes(tmp_path):
    """`torchrun --nproc_per_node 2 ... lef train` (gloo) runs two ranks to a common checkpoint."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
           "-m", "lef_tools.cli", "train", "-o", str(tmp_path / "ddp"), "--steps", "2", "--threads", "1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    _, ckpt = load_checkpoint(tmp_path / "ddp" / "last.pt")
    assert ckpt["step"] == 2


def test_the_device_path_trains_on_the_named_device_and_cuda_without_a_gpu_is_a_clear_error(tmp_path):
    """`device` moves the model, its inputs and the losses (the path `--device cuda` takes), run here on
    the CPU device given by name; asking for CUDA where torch sees none is an InputError, not a crash."""
    train(replace(_tiny_train_config(1), device="cpu"), tmp_path / "cpu")
    _, ckpt = load_checkpoint(tmp_path / "cpu" / "last.pt")
    assert ckpt["step"] == 1 and ckpt["train_config"]["device"] == "cpu"
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match="device"):
            train(replace(_tiny_train_config(1), device="cuda"), tmp_path / "cuda")


def test_the_shipped_file_drops_the_optimiser_keeps_the_weights_and_takes_the_chosen_alpha(tmp_path):
    from lef_model.checkpoint import ship

    train(_tiny_train_config(1), tmp_path)
    ship(tmp_path / "last.pt", tmp_path / "shipped.pt", (0.2, 0.4, 0.6))
    trained, _ = load_checkpoint(tmp_path / "last.pt")
    shipped, ckpt = load_checkpoint(tmp_path / "shipped.pt")
    assert "optimizer" not in ckpt and ckpt["step"] == 1
    assert shipped.cfg.iou_alpha == (0.2, 0.4, 0.6) and trained.cfg.iou_alpha != (0.2, 0.4, 0.6)
    for (name, a), b in zip(trained.state_dict().items(), shipped.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    assert trained.cfg.refine  # a new model refines by default; shipping can turn it off and on again
    ship(tmp_path / "last.pt", tmp_path / "plain.pt", refine=False)
    assert not load_checkpoint(tmp_path / "plain.pt")[0].cfg.refine
    ship(tmp_path / "plain.pt", tmp_path / "again.pt", refine=True)
    assert load_checkpoint(tmp_path / "again.pt")[0].cfg.refine
    from lef_model.config import (
        SHIP_DEFAULTS,  # what ships unless told otherwise: the one home of those values
    )

    plain = load_checkpoint(tmp_path / "plain.pt")[0].cfg
    shipped_values = {k: plain.grid.max_pillars if k == "max_pillars" else getattr(plain, k)
                      for k in SHIP_DEFAULTS}
    assert shipped_values == SHIP_DEFAULTS
    ship(tmp_path / "last.pt", tmp_path / "lean.pt", diffusion_seeds=256, diffusion_capacity=1024)
    lean = load_checkpoint(tmp_path / "lean.pt")[0].cfg
    assert (lean.diffusion_seeds, lean.diffusion_capacity, lean.refine) == (256, 1024, trained.cfg.refine)
    with pytest.raises(ValueError, match="diffusion_capacity"):
        ship(tmp_path / "last.pt", tmp_path / "broken.pt", diffusion_capacity=0)
    assert not (tmp_path / "broken.pt").exists()
    ship(tmp_path / "last.pt", tmp_path / "roomy.pt", max_pillars=300, coarse_capacity=(200, 100, 50))
    roomy = load_checkpoint(tmp_path / "roomy.pt")[0].cfg
    assert (roomy.grid.max_pillars, roomy.coarse_capacity) == (300, (200, 100, 50))
    assert roomy.grid.history_size == trained.cfg.grid.history_size
    with pytest.raises(ValueError, match="coarse_capacity"):
        ship(tmp_path / "last.pt", tmp_path / "broken.pt", coarse_capacity=(200, 100))


def test_the_moving_average_follows_the_weights_resumes_and_is_what_ships(tmp_path):
    """--ema: the checkpoint keeps the average beside the weights; it lies between the start and the last
    weights, a resumed run goes on from it (not from the weights), and `ship` writes the average."""
    from lef_model.checkpoint import ship
    from lef_model.train import update_average

    average = {"w": torch.zeros(2), "n": torch.zeros(1, dtype=torch.int64)}
    model = torch.nn.Module()
    model.register_buffer("w", torch.ones(2))
    model.register_buffer("n", torch.full((1,), 7))
    update_average(average, model, 0.9, 100)  # past the ramp: 0.9 * 0 + 0.1 * 1
    assert torch.allclose(average["w"], torch.full((2,), 0.1)) and average["n"].item() == 7
    update_average(average, model, 0.9, 0)  # the ramp's first step keeps 1 / 10 of the average
    assert torch.allclose(average["w"], torch.full((2,), 0.01 + 0.9))

    cfg = replace(_tiny_train_config(3), ema=0.5, lr=1e-2)
    train(replace(cfg, stop_step=2), tmp_path / "a")
    saved = load_checkpoint(tmp_path / "a" / "last.pt")[1]["ema"]
    start = LEF(small_config()).state_dict()
    train(cfg, tmp_path / "b")
    trained, ckpt = load_checkpoint(tmp_path / "b" / "last.pt")
    raw = trained.state_dict()
    moved = [k for k, v in raw.items() if v.is_floating_point() and not torch.equal(v, ckpt["ema"][k])]
    assert moved  # the average is not the weights
    ship(tmp_path / "b" / "last.pt", tmp_path / "b" / "shipped.pt")
    shipped, shipped_ckpt = load_checkpoint(tmp_path / "b" / "shipped.pt")
    assert shipped_ckpt["weights"] == "moving average"
    for k, v in shipped.state_dict().items():
        assert torch.equal(v, ckpt["ema"][k]), k
    assert set(start) == set(ckpt["ema"])
    train(cfg, tmp_path / "a")  # resumed at step 2: its average goes on from the saved one
    weights, resumed = load_checkpoint(tmp_path / "a" / "last.pt")
    assert resumed["step"] == 3
    d = min(0.5, 3 / 12)  # the ramp at the third step
    for k, v in weights.state_dict().items():
        if v.is_floating_point():
            assert torch.allclose(resumed["ema"][k], d * saved[k] + (1 - d) * v, atol=1e-6), k
    train(_tiny_train_config(1), tmp_path / "c")
    assert "ema" not in load_checkpoint(tmp_path / "c" / "last.pt")[1]


def test_stop_step_ends_the_run_early_on_the_full_schedule(tmp_path):
    """--stop-step 2 of a 4-step schedule: the checkpoint is at step 2 and its learning rate is the
    4-step schedule's, not a 2-step one's."""
    train(replace(_tiny_train_config(4), stop_step=2), tmp_path)
    _, ckpt = load_checkpoint(tmp_path / "last.pt")
    assert ckpt["step"] == 2
    log = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2]
    assert log[-1]["lr"] == learning_rate(_tiny_train_config(4), 1)


def test_lef_eval_scores_a_training_checkpoint_in_pytorch(tmp_path, capsys):
    from lef_tools.cli import main

    train(_tiny_train_config(1), tmp_path)
    out = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(tmp_path / "last.pt"), "--seeds", "0", "--frames", "2",
                 "--threads", "1", "-o", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["model"] == "TorchBackend" and report["settings"]["frames"] == 2
    assert set(report["results"]["classes"]) == {"vehicle", "pedestrian", "cyclist"}


def test_training_sequences_draw_their_lidar_from_the_named_presets(tmp_path):
    """Each sequence's sensor is drawn from `sensors` by its seed (the same seed, the same sensor); a run
    with presets trains; an unknown name is refused."""
    from dataclasses import replace

    from lef_runtime.errors import InputError
    from lef_sim.sim_config import SENSOR_PRESETS

    cfg = replace(_tiny_train_config(1), sensors=("hdl64e", "vlp32c"))
    drawn = [cfg.sequence_sim(1_000_000 + s) for s in range(20)]
    tables = {name: len(SENSOR_PRESETS[name]["elevations_deg"]) for name in cfg.sensors}
    assert {len(c.beam_elevations_deg()) for c in drawn} == set(tables.values())
    assert cfg.sequence_sim(1_000_003) == drawn[3]
    assert _tiny_train_config(1).sequence_sim(1_000_003) is None  # no presets: the simulator's own sensor
    train(replace(_tiny_train_config(1), sensors=("os1_64",)), tmp_path)
    assert load_checkpoint(tmp_path / "last.pt")[1]["train_config"]["sensors"] == ["os1_64"]
    with pytest.raises(InputError, match="sensors"):
        replace(cfg, sensors=("hdl65",))
    rows = replace(cfg, parked_rows=0.3)  # the kerbs of every drawn sensor's world and of the simulator's own
    assert rows.sequence_sim(1_000_003).parked_row_share == 0.3
    assert replace(_tiny_train_config(1), parked_rows=0.3).sequence_sim(5).parked_row_share == 0.3
    with pytest.raises(InputError, match="parked_rows"):
        replace(cfg, parked_rows=2.0)


def test_a_share_of_the_training_sequences_is_drawn_in_the_named_world_each_by_its_seed():
    """--world-share: each sequence is drawn in --world or in the validation world by its seed alone (the same
    seed, the same world); 1 draws every one in --world, 0 none; a share outside [0, 1] is refused."""
    from lef_runtime.errors import InputError
    from lef_sim.sim_config import WORLDS

    cfg = replace(_tiny_train_config(1), sensors=("hdl64e",), world="clutter")
    seeds = range(1_000_000, 1_000_200)
    def worlds(share):
        shared = replace(cfg, world_share=share)
        return [shared.sequence_sim(s).clutter == WORLDS["clutter"] for s in seeds]
    assert all(worlds(1.0)) and not any(worlds(0.0))
    mixed = worlds(0.3)
    assert 0.2 < sum(mixed) / len(mixed) < 0.4
    assert worlds(0.3) == mixed
    older = {k: v for k, v in _as_dict(cfg).items() if k != "world_share"}  # a run from before the option
    assert TrainConfig.from_dict(older).world_share == 1.0
    with pytest.raises(InputError, match="world_share"):
        replace(cfg, world_share=1.5)


def test_each_training_sequence_draws_its_intensity_response_by_its_seed():
    """--intensity-gamma g: each sequence's SimConfig.intensity_gamma is drawn log-uniform in [1/g, g] by its
    seed (the same seed, the same response), with or without sensor presets; 1 leaves the simulator's own,
    and a run from before the option reads 1."""
    seeds = range(1_000_000, 1_000_200)
    for sensors in ((), ("hdl64e",)):
        cfg = replace(_tiny_train_config(1), sensors=sensors, intensity_gamma=3.0)
        drawn = np.array([cfg.sequence_sim(s).intensity_gamma for s in seeds])
        assert drawn.min() >= 1 / 3 - 1e-9 and drawn.max() <= 3 + 1e-9
        assert (drawn < 0.6).any() and (drawn > 1.7).any() and abs(np.median(np.log(drawn))) < 0.2
        assert cfg.sequence_sim(1_000_007).intensity_gamma == drawn[7]
    assert replace(_tiny_train_config(1), sensors=("hdl64e",)).sequence_sim(5).intensity_gamma == 1.0
    older = {k: v for k, v in _as_dict(cfg).items() if k != "intensity_gamma"}
    assert TrainConfig.from_dict(older).intensity_gamma == 1.0


def test_a_run_can_start_from_another_models_weights_matched_by_name(tmp_path):
    """--init: LEF starts from a single-frame checkpoint; every weight it shares is copied, only the
    fusion stage's stay fresh, and the run trains from step 0. A checkpoint of another width is refused."""
    from lef_model.train import initialise_from

    single = replace(_tiny_train_config(1), model=small_config("none"))
    train(single, tmp_path / "single")
    source, _ = load_checkpoint(tmp_path / "single" / "last.pt")
    lef = LEF(small_config())
    fresh = initialise_from(lef, tmp_path / "single" / "last.pt")
    assert fresh and all(name.startswith("fusion.") for name in fresh)
    for name, value in source.state_dict().items():
        assert torch.equal(lef.state_dict()[name], value), name
    train(replace(_tiny_train_config(1), init=str(tmp_path / "single" / "last.pt")), tmp_path / "lef")
    _, ckpt = load_checkpoint(tmp_path / "lef" / "last.pt")
    assert ckpt["step"] == 1 and ckpt["train_config"]["init"].endswith("last.pt")
    base = small_config()
    narrow = replace(base, d_model=8, heads=1, pfn_dim=8, time_dim=4, grid=replace(base.grid, history_dim=8))
    (tmp_path / "other").mkdir()
    save_checkpoint(tmp_path / "other" / "last.pt", LEF(narrow))
    with pytest.raises(InputError, match="another shape"):
        initialise_from(lef, tmp_path / "other" / "last.pt")


def test_a_crop_keeps_the_boxes_it_cuts_only_with_long_targets():
    """overlaps_grid keeps a bus whose centre lies past the crop's edge but whose body reaches into it,
    and drops one wholly outside; the sampler keeps cut boxes unless told not to ("round" targets)."""
    from lef_model.data import crop_grid, overlaps_grid

    crop = crop_grid(small_config().grid, 9.6, 128, 32)
    boxes = np.array([[15.0, 0.0, 1.6, 12.0, 2.5, 3.2, 0.0],  # centre out, front 9 m into the crop
                      [15.0, 0.0, 1.6, 12.0, 2.5, 3.2, np.pi / 2],  # turned across: wholly outside
                      [0.0, 0.0, 0.8, 4.4, 1.9, 1.6, 0.3]])
    assert overlaps_grid(boxes, crop).tolist() == [True, False, True]
    cfg = replace(small_config(), grid=crop)
    kept = [SequenceSampler(1_000_123, 2, cfg, keep_cut_boxes=keep).passes([1])[0].boxes
            for keep in (True, False)]
    centres_in = (np.abs(kept[0][:, :2]) < 9.6).all(axis=1)
    assert len(kept[1]) == int(centres_in.sum()) and len(kept[0]) > len(kept[1])  # this frame has a cut box
    assert (np.abs(kept[1][:, :2]) < 9.6).all()


def test_the_targets_option_is_checked_and_an_older_run_reads_as_round():
    with pytest.raises(InputError, match="targets"):
        replace(_tiny_train_config(1), targets="square")
    stored = json.loads(json.dumps(__import__("dataclasses").asdict(_tiny_train_config(1))))
    del stored["targets"]
    assert TrainConfig.from_dict(stored).targets == "round"


def test_a_turned_crop_turns_points_boxes_and_ego_motion_together():
    """With a yaw the crop frame is the vehicle frame moved to the centre and turned about it: each box
    keeps the points it held, its heading turns by the yaw, and prev_from_cur is conjugated the same way."""
    from lef_model.config import ModelConfig
    from lef_model.data import crop_grid, crop_transform
    from lef_runtime.geometry import points_in_boxes

    small = small_config()
    crop = crop_grid(ModelConfig().grid, 25.6, 8192, 64)
    cfg = replace(small, grid=replace(crop, history_dim=small.d_model))
    sampler = SequenceSampler(1_000_123, 6, cfg)
    centre, yaw = (2.0, -1.0), np.radians(70.0)
    plain, turned = sampler.passes([2, 4], centre), sampler.passes([2, 4], centre, yaw)
    frame = sampler.frames[4]
    boxes = [transform_boxes(crop_transform(centre, a), frame.boxes) for a in (0.0, yaw)]
    assert np.allclose(boxes[1][:, 6], np.angle(np.exp(1j * (boxes[0][:, 6] + yaw))), atol=1e-5)
    for p, b in zip((plain[1], turned[1]), boxes, strict=True):  # each pass holds its turned boxes
        assert len(p.boxes) and (np.abs(p.boxes[:, None] - b[None]).max(axis=2).min(axis=1) < 1e-3).all()

    def held(p, b) -> np.ndarray:  # (G,) the pass's points inside each box
        points, count = p.inputs[c.POINTS], p.inputs[c.NUM_POINTS]
        pts = points[np.arange(points.shape[1])[None] < count[:, None]]
        return points_in_boxes(pts[:, :3].astype(np.float64), b.astype(np.float64)).sum(axis=0)

    whole = ((np.abs(boxes[0][:, :2]) < 12.8).all(1) & (np.abs(boxes[1][:, :2]) < 12.8).all(1)
             & (frame.num_points > 20))
    assert whole.sum() >= 2
    before, after = held(plain[1], boxes[0])[whole], held(turned[1], boxes[1])[whole]
    # the pillars' point capacity keeps other points once they are turned: about the same number
    assert (before > 0).all() and (np.abs(after - before) <= 0.15 * before + 2).all()
    moved = transform_points(crop_transform(centre, yaw), frame.points[:, :3].astype(np.float64))
    points, count = turned[1].inputs[c.POINTS], turned[1].inputs[c.NUM_POINTS]
    kept = points[np.arange(points.shape[1])[None] < count[:, None]][:, :3]
    assert cKDTree(moved).query(kept)[0].max() < 1e-3  # every point the pass holds is a turned point
    m = turned[1].inputs[c.PREV_FROM_CUR].astype(np.float64)
    rel = relative_pose(sampler.frames[2].pose, sampler.frames[4].pose)
    t = crop_transform(centre, yaw)
    p_cur = np.array([1.5, 0.5, 0.0, 1.0])
    assert np.allclose(m @ t @ p_cur, t @ rel @ p_cur, atol=1e-4)


def test_the_rotate_option_is_checked_and_an_older_run_reads_as_unturned():
    with pytest.raises(InputError, match="rotate"):
        replace(_tiny_train_config(1), rotate=200.0)
    stored = json.loads(json.dumps(__import__("dataclasses").asdict(_tiny_train_config(1))))
    del stored["rotate"]
    assert TrainConfig.from_dict(stored).rotate == 0.0
    assert TrainConfig().rotate == 180.0


def test_rotate_share_turns_that_share_of_the_crops_the_same_way_as_all_turned():
    with pytest.raises(InputError, match="rotate_share"):
        TrainConfig(rotate_share=1.5)
    def yaws(share: float) -> np.ndarray:
        cfg = TrainConfig(rotate=180.0, rotate_share=share)
        return np.array([crop_yaw(cfg, np.random.default_rng([0, k])) for k in range(400)])
    every, half, none = yaws(1.0), yaws(0.5), yaws(0.0)
    assert (every != 0).all() and (none == 0).all()
    turned = half != 0
    assert 0.4 < turned.mean() < 0.6
    assert np.array_equal(half[turned], every[turned])
    assert np.abs(every).max() <= np.pi and np.abs(every).max() > 3.0
    stored = json.loads(json.dumps(__import__("dataclasses").asdict(_tiny_train_config(1))))
    del stored["rotate_share"]
    assert TrainConfig.from_dict(stored).rotate_share == 1.0


def test_a_run_from_before_the_box_refinement_resumes_with_it_on(tmp_path):
    """A checkpoint whose stored config predates `refine` (no weights, no part in the losses) resumes
    under a config that has it; one of another model is still refused."""
    train(_tiny_train_config(1), tmp_path)
    ckpt = torch.load(tmp_path / "last.pt", weights_only=True)
    del ckpt["model_config"]["refine"]
    torch.save(ckpt, tmp_path / "last.pt")
    train(_tiny_train_config(2), tmp_path)
    assert load_checkpoint(tmp_path / "last.pt")[1]["step"] == 2
    other = _tiny_train_config(3)
    with pytest.raises(ValueError, match="another model config"):
        train(replace(other, model=replace(other.model, heading="sincos")), tmp_path)


def test_point_stacking_starts_from_the_single_frame_weights_with_its_time_lag_channel_at_zero(tmp_path):
    """--init across point channels: the stacking model (x, y, z, intensity, time lag) takes every pillar
    net column of the single-frame model by name, its time-lag column starts at zero, and so on points
    whose lag is 0 it gives the single-frame model's pillar features."""
    from lef_model.config import variant_config
    from lef_model.train import initialise_from

    single = LEF(small_config("none"))
    save_checkpoint(tmp_path / "single.pt", single)
    stacking = LEF(variant_config("early_to_early", small_config("none")))
    initialise_from(stacking, tmp_path / "single.pt")
    w, w1 = stacking.pillars.linear.weight, single.pillars.linear.weight
    assert w.shape[1] == w1.shape[1] + 1
    assert torch.equal(w[:, 2], torch.zeros_like(w[:, 2]))
    assert torch.equal(w[:, :2], w1[:, :2]) and torch.equal(w[:, 3:], w1[:, 2:])
    points = torch.randn(6, 4, 4)
    coords = torch.tensor([[5, 5], [5, 6], [7, 1], [2, 2], [3, 9], [8, 8]])
    count, rows = torch.full((6,), 4), torch.arange(6)
    lagged = torch.cat([points, torch.zeros(6, 4, 1)], dim=2)
    torch.testing.assert_close(stacking.pillars(lagged, rows, count, coords),
                               single.pillars(points, rows, count, coords))


def test_a_checkpoint_at_the_shipped_capacities_keeps_its_weights_and_below_them_its_outputs(small_model):
    """`at_shipped_capacities` (what `lef ablate` scores with "shipped_capacities"): the capacities of
    config.SHIP_DEFAULTS, the same weights, and on a frame that fills none of the capacities the same
    boxes and next state (padding rows only)."""
    import numpy as np
    from lef_model.checkpoint import at_shipped_capacities
    from lef_model.config import SHIP_DEFAULTS
    from model_fixtures import frame_inputs, random_points

    roomy = at_shipped_capacities(small_model)
    assert (roomy.cfg.grid.max_pillars, roomy.cfg.coarse_capacity, roomy.cfg.diffusion_capacity) == (
        SHIP_DEFAULTS["max_pillars"], SHIP_DEFAULTS["coarse_capacity"], SHIP_DEFAULTS["diffusion_capacity"])
    assert small_model.cfg.grid.max_pillars < roomy.cfg.grid.max_pillars and not roomy.training
    for (name, a), b in zip(small_model.state_dict().items(), roomy.state_dict().values(), strict=True):
        assert torch.equal(a, b), name
    points = random_points(np.random.default_rng(3), 40)  # 40 pillars: no stride over its capacity
    with torch.no_grad():
        small = small_model.step(frame_inputs(small_model.cfg, points))
        large = roomy.step(frame_inputs(roomy.cfg, points))
    assert bool(small["box_valid"].any()) and int(small["diffusion_overflow"][0]) == 0
    for name, value in small.items():
        assert torch.equal(value, large[name]), name
    from dataclasses import replace as swap  # a model with more room than what ships keeps its own
    big_grid = swap(small_model.cfg.grid, max_pillars=2 * SHIP_DEFAULTS["max_pillars"])
    big = LEF(swap(small_model.cfg, grid=big_grid, coarse_capacity=(16384, 1, 1)))
    kept = at_shipped_capacities(big).cfg
    assert kept.grid.max_pillars == 2 * SHIP_DEFAULTS["max_pillars"]
    assert kept.coarse_capacity == (16384, *SHIP_DEFAULTS["coarse_capacity"][1:])
