"""Training: recurrent unroll with stop-gradient, stochastic-length FrameDrop, AdamW with warm-up and
cosine decay, checkpoints that carry their config and resume, `torchrun` data parallel (gloo / NCCL)."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from lef_runtime import contract as c
from lef_runtime.errors import InputError

from .checkpoint import load_checkpoint, save_checkpoint
from .config import ModelConfig
from .data import SequenceSampler, fixed_history, frame_drop
from .dense_head import head_grid
from .losses import detection_loss
from .model import LEF
from .targets import build_targets
from .train_config import TrainConfig

TRAIN_SEED_BASE = 1_000_000  # training sequences use seeds from here on; validation uses seeds below it
LENGTH_SIGMA_DIVISOR = 12.0  # "long" targets: the heatmap's sigma along a box is at least its length / 12


def learning_rate(cfg: TrainConfig, step: int) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    progress = min((step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1), 1.0)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * progress)))


def average_weights(model: LEF) -> dict[str, torch.Tensor]:
    """A detached copy of the model's weights, the start of their moving average."""
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def update_average(average: dict[str, torch.Tensor], model: LEF, decay: float, step: int) -> None:
    """One step of the weights' exponential moving average. Its decay ramps up as (1 + step) / (10 +
    step) until it reaches `decay`, so the first steps do not keep the start's weights for long; integer
    buffers are copied."""
    d = min(decay, (1 + step) / (10 + step))
    with torch.no_grad():
        for k, v in model.state_dict().items():
            if v.is_floating_point():
                average[k].mul_(d).add_(v.detach(), alpha=1.0 - d)
            else:
                average[k].copy_(v)


def crop_yaw(cfg: TrainConfig, rng: np.random.Generator) -> float:
    """A sample's crop turn (radians): uniform in +-rotate degrees for a `rotate_share` of the samples,
    else 0. The share's draw comes after the yaw's, so a sample turned at share 1 turns the same way
    at any share that turns it."""
    yaw = float(np.radians(rng.uniform(-cfg.rotate, cfg.rotate))) if cfg.rotate > 0 else 0.0
    if cfg.rotate_share < 1.0 and rng.random() >= cfg.rotate_share:
        yaw = 0.0
    return yaw


def unroll(model: LEF, passes, grid, device: torch.device | str = "cpu") -> tuple[dict, object]:
    """Run the passes in order, feeding the state back; gradients only through the last pass."""
    state = {k: torch.from_numpy(v).to(device) for k, v in grid.empty_state().items()}
    for i, p in enumerate(passes):
        inputs = {k: torch.from_numpy(v).to(device) for k, v in p.inputs.items()} | state
        last = i == len(passes) - 1
        with torch.set_grad_enabled(last and model.training):
            out = model(inputs)
        state = {inp: out[o].detach() for o, inp in c.STATE_FEEDBACK.items()}  # stop-gradient
    return out, passes[-1]


def _distributed() -> tuple[int, int]:
    if "WORLD_SIZE" in os.environ and int(os.environ["WORLD_SIZE"]) > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    if dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _device(name: str) -> torch.device:
    """The training device: a process of a multi-GPU `torchrun` takes the GPU of its local rank."""
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise InputError("device", "cpu, or cuda on a machine where torch sees a GPU",
                             f"{name!r} (torch.cuda.is_available() is False)")
        if device.index is None and "LOCAL_RANK" in os.environ:
            device = torch.device("cuda", int(os.environ["LOCAL_RANK"]))
        torch.cuda.set_device(device)
    return device


StepCallback = Callable[[int, int, dict[str, float]], None]  # (step done, last step, losses) after each step


def train(cfg: TrainConfig, out_dir: str | Path, resume: bool = True, on_step: StepCallback | None = None
          ) -> Path:
    """Train into out_dir (checkpoint `last.pt`, `log.jsonl`); resume from `last.pt` if present.
    on_step(step, last_step, losses) is called on rank 0 after each optimiser step (the CLI's progress)."""
    out_dir = Path(out_dir)
    rank, world = _distributed()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    crop_cfg = cfg.crop_model()
    device = _device(cfg.device)
    model = LEF(crop_cfg).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, average = 0, None
    ckpt_path = out_dir / "last.pt"
    if resume and ckpt_path.exists():
        deployed, ckpt = load_checkpoint(ckpt_path)
        # the box refinement has no weights and no part in the losses: a run may resume with it switched
        if replace(deployed.cfg, refine=cfg.model.refine).to_dict() != cfg.model.to_dict():
            raise ValueError(f"{ckpt_path} holds another model config; train into a new folder")
        model.load_state_dict(deployed.state_dict())  # onto the model's device
        opt.load_state_dict(ckpt["optimizer"])
        step = ckpt["step"]
        average = ckpt.get("ema")
    elif cfg.init:
        initialise_from(model, cfg.init)
    if cfg.ema <= 0:
        average = None
    elif step == 0 or average is None:
        average = average_weights(model)
    else:
        average = {k: v.to(device) for k, v in average.items()}
    model.train()
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device] if device.type == "cuda"
                                                        else None)
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "train_config.json").write_text(json.dumps(_as_dict(cfg), indent=2))
    grid = crop_cfg.grid
    full = cfg.model.grid
    start = time.monotonic()
    last_step = min(cfg.steps, cfg.stop_step) if cfg.stop_step else cfg.steps
    sampler, sampler_id = None, -1
    while step < last_step:
        opt.zero_grad(set_to_none=True)
        totals: dict[str, float] = {}
        for micro in range(cfg.accumulate):
            sample = (step * cfg.accumulate + micro) * world + rank  # global sample index
            seq = sample // cfg.samples_per_sequence
            if seq != sampler_id:
                seq_seed = TRAIN_SEED_BASE + cfg.seed * 100_000 + seq
                sim = cfg.sequence_sim(seq_seed)
                sampler = SequenceSampler(seq_seed, cfg.frames_per_sequence, crop_cfg, sim,
                                          keep_cut_boxes=cfg.targets == "long")
                sampler_id = seq
            rng = np.random.default_rng([cfg.seed, sample])
            target = int(rng.integers(cfg.history_window, cfg.frames_per_sequence))
            indices = (frame_drop(rng, target, cfg.max_history, cfg.history_window) if cfg.frame_drop
                       else fixed_history(target, cfg.max_history))
            centre = (rng.uniform(full.x_min + cfg.crop, full.x_max - cfg.crop),
                      rng.uniform(full.y_min + cfg.crop, full.y_max - cfg.crop))
            yaw = crop_yaw(cfg, rng)
            if cfg.model.fusion == "none":  # the single-frame model ignores the history: skip its passes
                indices = indices[-1:]
            out, last = unroll(net, sampler.passes(indices, centre, yaw), grid, device)
            losses = frame_loss(crop_cfg, out, torch.from_numpy(last.boxes), torch.from_numpy(last.labels),
                                LENGTH_SIGMA_DIVISOR if cfg.targets == "long" else 0.0, cfg.corner_weight,
                                device)
            (losses["loss"] / cfg.accumulate).backward()
            for k, v in losses.items():
                totals[k] = totals.get(k, 0.0) + float(v.detach()) / cfg.accumulate
        lr = learning_rate(cfg, step)
        for group in opt.param_groups:
            group["lr"] = lr
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        if average is not None:
            update_average(average, model, cfg.ema, step)
        step += 1
        if on_step is not None and rank == 0:
            on_step(step, last_step, totals)
        out_of_time = cfg.time_budget_min > 0 and time.monotonic() - start > cfg.time_budget_min * 60
        if world > 1:  # every process stops at the same step
            flag = torch.tensor([float(out_of_time)], device=device)
            dist.broadcast(flag, 0)
            out_of_time = bool(flag.item())
        if rank == 0:
            with open(out_dir / "log.jsonl", "a") as log:
                log.write(json.dumps({"step": step, "lr": lr, **totals,
                                      "elapsed_s": round(time.monotonic() - start, 1)}) + "\n")
            if step % cfg.checkpoint_every == 0 or step == last_step or out_of_time:
                save_checkpoint(ckpt_path, model, config=cfg.model, train_config=_as_dict(cfg),
                                optimizer=opt.state_dict(), step=step,
                                **({"ema": average} if average is not None else {}))
        if out_of_time:
            break
    if world > 1:
        dist.barrier()
    return ckpt_path


def frame_loss(model_cfg: ModelConfig, out: dict, boxes: torch.Tensor, labels: torch.Tensor,
               length_sigma_divisor: float = 0.0, corner_weight: float = 1.0,
               device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """`detection_loss` of one frame's model outputs against its ground truth: the targets are built on the
    stride-1 tokens and, for a head at another stride, on the head's cells of its grid (on the CPU)."""
    def targets(grid, coords, valid):
        return build_targets(grid, coords.cpu(), valid.cpu(), boxes, labels, model_cfg.center_sigma_min,
                             length_sigma_divisor, model_cfg.heading).to(device)

    grid = model_cfg.grid
    stride1 = targets(grid, out["token_coords"], out["token_valid"])
    hg = head_grid(grid, model_cfg.head_stride)
    head = targets(hg, out["head_coords"], out["head_valid"]) if model_cfg.head_stride != 1 else None
    return detection_loss(out, stride1, grid, corner_weight=corner_weight, head=head, head_grid=hg)


def initialise_from(model: LEF, path: str | Path) -> list[str]:
    """Copy into `model` the weights of the checkpoint at `path` that it shares by name; returns the names
    of the model's weights left as initialised. A checkpoint whose shared weights differ in shape (another
    width) or that shares none is refused. Another diffusion kernel is not another width: the offsets
    the two kernels share (the centre k x k of the larger) are copied, the rest keep their initial values.
    Other point channels are not either: the pillar net's columns are matched by name, and a channel the
    source lacks (point stacking's time lag) starts at zero."""
    source_model = load_checkpoint(path)[0]
    source, own = source_model.state_dict(), model.state_dict()
    taken = {k: v for k, v in source.items() if k in own}
    offset = "diffusion.offset"
    if offset in taken and taken[offset].shape != own[offset].shape \
            and taken[offset].shape[1] == own[offset].shape[1]:  # another kernel of the same width
        taken[offset] = _shared_offsets(taken[offset], source_model.diffusion.offsets, own[offset],
                                        model.diffusion.offsets)
    pillar = "pillars.linear.weight"
    if pillar in taken and taken[pillar].shape[0] == own[pillar].shape[0] \
            and taken[pillar].shape != own[pillar].shape:  # other point channels (stacking's time lag)
        taken[pillar] = _shared_columns(taken[pillar], source_model.cfg.grid.point_features, own[pillar],
                                        model.cfg.grid.point_features)
    ratio = source_model.cfg.head_stride / model.cfg.head_stride
    if ratio != 1.0:  # the box offsets dx, dy are in cells of the head's grid
        for name in ("heads.regression.3.weight", "heads.regression.3.bias"):
            taken[name] = taken[name].clone()
            taken[name][:2] *= ratio
    other = [k for k, v in taken.items() if own[k].shape != v.shape]
    if other or not taken:
        got = (f"{len(other)} shared weights of another shape, e.g. {other[0]}" if other
               else "no shared weight")
        raise InputError("init", f"a checkpoint of the same widths as the model ({path})", got)
    model.load_state_dict(taken, strict=False)
    return sorted(set(own) - set(taken))


def _pillar_columns(point_features: tuple[str, ...]) -> list[str]:
    """The names of the pillar net's input columns (`PillarFeatureNet`): the point channels after x, y,
    then the offsets to the pillar's mean and centre."""
    return [*point_features[2:], "x-mean", "y-mean", "z-mean", "x-centre", "y-centre"]


def _shared_columns(source: torch.Tensor, source_features: tuple[str, ...], own: torch.Tensor,
                    own_features: tuple[str, ...]) -> torch.Tensor:
    """The pillar net's first weight (C, in) for `own_features`, each column the source's of the same
    name; a channel the source lacks (stacking's time lag) starts at zero, so the model starts as the
    source on the same points."""
    out = torch.zeros_like(own)
    columns = {name: i for i, name in enumerate(_pillar_columns(source_features))}
    for i, name in enumerate(_pillar_columns(own_features)):
        if name in columns:
            out[:, i] = source[:, columns[name]]
    return out


def _shared_offsets(source: torch.Tensor, source_offsets: list, own: torch.Tensor, own_offsets: list
                    ) -> torch.Tensor:
    """`own` (k, d) offset embeddings, each offset the source kernel also has taken from `source`."""
    out = own.clone()
    rows = {offset: i for i, offset in enumerate(source_offsets)}
    for i, offset in enumerate(own_offsets):
        if offset in rows:
            out[i] = source[rows[offset]]
    return out


def _as_dict(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(asdict(cfg)))
