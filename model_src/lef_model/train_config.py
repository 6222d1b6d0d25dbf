"""What a training run is: `TrainConfig`, stored in every run folder and checkpoint. Torch-free, so that the
command line can offer its fields (`options.option`) without the train extra."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from lef_runtime.errors import InputError
from lef_sim.sim_config import SENSOR_PRESETS, WORLDS, SimConfig, sensor_preset

from .config import ModelConfig
from .data import crop_grid
from .options import choice, names_of, number, option, text

TARGETS = ("round", "long")  # TrainConfig.targets


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    steps: int = option(2400, parse=number(int, 1),
                        help="optimiser steps: the schedule of the warm-up and the cosine decay")
    accumulate: int = 2  # samples per optimiser step (per process)
    lr: float = option(2e-3, parse=number(float, 0.0, low_open=True),
                       help="peak learning rate of the warm-up and cosine schedule")
    weight_decay: float = 0.01
    ema: float = option(0.0, parse=number(float, 0.0, 1.0, low_open=False),
                        help="decay per step of an exponential moving average of the weights, kept in the "
                        "checkpoint beside them; `lef ship` ships the average (0: none)")
    warmup: int = 150  # linear warm-up steps, then cosine decay to 5% of the peak
    max_history: int = 2  # FrameDrop: each sample unrolls 0..max_history earlier frames
    history_window: int = 5  # ... drawn from this many frames before the target
    frame_drop: bool = True  # off (an ablation): always the max_history frames right before the target
    crop: float = 25.6  # half-size (m) of the square crop trained on; its centre is drawn in the full grid
    crop_pillars: int = 8192  # crop capacities (the deployed grid keeps the model config's)
    crop_history: int = 1024
    crop_coarse: tuple[int, ...] = (4096, 2048, 1024)
    frames_per_sequence: int = 30  # frames simulated per training sequence
    samples_per_sequence: int = 12  # samples drawn from one sequence before the next is simulated
    seed: int = option(0, parse=number(int, 0, 2**32 - 1), help="offsets the training sequences and sampling")
    threads: int = option(2, parse=number(int, 1), help="torch intra-op threads per process")
    device: str = option("cpu", parse=text, help="torch device: cpu, or cuda (the model, its inputs and the "
                         "losses on the GPU; the targets are built on the CPU)")
    checkpoint_every: int = 50  # optimiser steps between checkpoints
    time_budget_min: float = option(0.0, parse=number(float, 0.0),
                                    help="stop with a checkpoint after this many minutes (0: run all steps)")
    stop_step: int = option(0, parse=number(int, 1),
                            help="stop with a checkpoint after this step; the learning-rate schedule stays "
                            "that of --steps (the shipped models: --stop-step 2000 of 2400; 0: off)")
    sensors: tuple[str, ...] = option((), parse=names_of(SENSOR_PRESETS), metavar="NAME,NAME",
                                      help="draw each training sequence's LiDAR from these presets, e.g. "
                                      "hdl64e,vlp32c; a name given twice is drawn twice as often (of "
                                      f"{', '.join(sorted(SENSOR_PRESETS))}; (): sim64, the simulator's own)")
    parked_rows: float = option(0.0, parse=number(float, 0.0, 1.0),
                                help="the share of kerbs in the training world lined with parked cars bumper "
                                "to bumper, as on city streets (0: the validation world's scattered parking)")
    world: str = option("validation", parse=choice(sorted(WORLDS)), metavar="|".join(sorted(WORLDS)),
                        help="the world every training sequence is drawn in: validation, the world every "
                        "figure of the project is measured in, or clutter, which adds street furniture, "
                        "trees, fences, parked two-wheelers and the ego's own returns as hard negatives")
    world_share: float = option(1.0, parse=number(float, 0.0, 1.0),
                                help="the share of training sequences drawn in --world, each by its seed; "
                                "the others are drawn in the validation world")
    intensity_gamma: float = option(1.0, parse=number(float, 1.0, 10.0),
                                    help="draw each training sequence's intensity response (the returns' "
                                    "intensity raised to a power, SimConfig.intensity_gamma) log-uniform in "
                                    "[1/this, this] by its seed, as real sensors scale intensity apart "
                                    "(1: the simulator's own)")
    init: str = option("", parse=text, metavar="CHECKPOINT",
                       help="start a new run from this checkpoint's weights, matched by name; another width "
                       "is refused (e.g. LEF from the single-frame model, whose fusion stage starts as the "
                       "identity). A run folder that resumes ignores it ('': random weights)")
    corner_weight: float = option(1.0, parse=number(float, 0.0),
                                  help="weight of the corner loss on the decoded box (0 leaves it out)")
    targets: str = option("long", parse=choice(TARGETS),
                          help="long: a training crop keeps the boxes it cuts (their visible part is "
                          "foreground, with no heatmap peak), and the heatmap is stretched along buses and "
                          "trucks (targets.build_targets); round: the targets before (centre-in-crop boxes, "
                          "round heatmaps)")
    rotate: float = option(180.0, parse=number(float, 0.0, 180.0),
                           help="turn each training crop by a yaw drawn in +-this many degrees about its "
                           "centre (the simulated vehicles mostly point along the ego's axis; 0: no turn)")
    rotate_share: float = option(1.0, parse=number(float, 0.0, 1.0),
                                 help="the share of training crops turned; the others keep the ego's axis, "
                                 "along which most vehicles point")

    def __post_init__(self) -> None:
        if not 0.0 <= self.rotate <= 180.0:
            raise InputError("rotate", "degrees in [0, 180]", repr(self.rotate))
        if not 0.0 <= self.rotate_share <= 1.0:
            raise InputError("rotate_share", "a share in [0, 1]", repr(self.rotate_share))
        if not 0.0 <= self.parked_rows <= 1.0:
            raise InputError("parked_rows", "a share in [0, 1]", repr(self.parked_rows))
        if self.targets not in TARGETS:
            raise InputError("targets", f"one of {TARGETS}", repr(self.targets))
        if self.world not in WORLDS:
            raise InputError("world", f"one of {sorted(WORLDS)}", repr(self.world))
        if not 0.0 <= self.world_share <= 1.0:
            raise InputError("world_share", "a share in [0, 1]", repr(self.world_share))
        unknown = sorted(set(self.sensors) - set(SENSOR_PRESETS))
        if unknown:
            raise InputError("sensors", f"names from {sorted(SENSOR_PRESETS)}", ", ".join(unknown))

    @classmethod
    def from_dict(cls, values: dict) -> TrainConfig:
        values = dict(values)
        values["model"] = ModelConfig.from_dict(values["model"])
        values["crop_coarse"] = tuple(values["crop_coarse"])
        values["sensors"] = tuple(values.get("sensors", ()))
        values.setdefault("targets", "round")  # a run from before TrainConfig.targets
        values.setdefault("rotate", 0.0)  # ... and before TrainConfig.rotate
        values.setdefault("rotate_share", 1.0)  # ... and before TrainConfig.rotate_share
        values.setdefault("world", "validation")  # ... and before TrainConfig.world
        values.setdefault("world_share", 1.0)  # ... and before TrainConfig.world_share
        values.setdefault("intensity_gamma", 1.0)  # ... and before TrainConfig.intensity_gamma
        return cls(**values)

    def sequence_sim(self, seq_seed: int) -> SimConfig | None:
        """The simulator of one training sequence: a preset drawn from `sensors` by the sequence's seed,
        or None (the simulator's own sensor), with `parked_rows` of its kerbs lined bumper to bumper, in
        the named `world` (or, for the sequences that `world_share` leaves out, the validation world), and
        the intensity response drawn by `intensity_gamma`."""
        drawn = self.world_share >= 1.0 or np.random.default_rng([seq_seed, 8]).random() < self.world_share
        clutter = WORLDS[self.world if drawn else "validation"]
        gamma = 1.0
        if self.intensity_gamma > 1.0:
            spread = np.log(self.intensity_gamma)
            gamma = float(np.exp(np.random.default_rng([seq_seed, 9]).uniform(-spread, spread)))
        if not self.sensors:
            return (SimConfig(parked_row_share=self.parked_rows, clutter=clutter, intensity_gamma=gamma)
                    if self.parked_rows or clutter.any or gamma != 1.0 else None)
        pick = int(np.random.default_rng([seq_seed, 7]).integers(len(self.sensors)))
        return sensor_preset(self.sensors[pick], parked_row_share=self.parked_rows, clutter=clutter,
                             intensity_gamma=gamma)

    def crop_model(self) -> ModelConfig:
        """The model config trained on: the deployed one on the crop grid."""
        grid = crop_grid(self.model.grid, self.crop, self.crop_pillars, self.crop_history)
        return replace(self.model, grid=grid, coarse_capacity=self.crop_coarse)
