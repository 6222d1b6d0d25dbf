"""What each change of the graph costs the shipped single-frame weights before any training.

Each variant is the shipped single-frame model with config fields changed and every weight it shares
copied (`initialise_from`; a smaller diffusion kernel takes the centre of the 9 x 9 offsets, a removed
layer or block is dropped), scored as experiments/dense_head_accuracy.py scores (validation seeds 4-5 x
20 frames, LEVEL_1 3D AP at Waymo's IoU and two looser ones, one thread). A change the network shrugs
off untrained is a cheap one to train; one that drops a class shows where the network leans on it.
    python experiments/untrained_probe.py OUT.json NAME:FIELD=VALUE,... ...
(VALUE as in experiments/variant_timing.py). The shipped model itself is scored as "shipped".
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import torch
from dense_head_accuracy import FRAMES, SEEDS, placement
from lef_model.checkpoint import load_checkpoint, save_checkpoint
from lef_model.model import LEF
from lef_model.train import initialise_from
from variant_timing import parse

CHECKPOINT = "model_src/lef_model/weights/lef_single.pt"


def main(out: Path, variants: list[str]) -> None:
    base, _ = load_checkpoint(CHECKPOINT)
    report = {"checkpoint": CHECKPOINT, "seeds": list(SEEDS), "frames": FRAMES, "models": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for variant in ["shipped:", *variants]:
            name, changes = parse(variant)
            path = CHECKPOINT
            if changes:
                torch.manual_seed(0)
                model = LEF(dataclasses.replace(base.cfg, **changes)).eval()
                initialise_from(model, CHECKPOINT)
                path = str(Path(tmp) / f"{name}.pt")
                save_checkpoint(path, model)
            listed = {k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()}
            report["models"][name] = {"changes": listed, **placement(path)}
            strict = report["models"][name]["strict"]
            print(name, {c: round(100 * strict[c]["ap_3d"], 1) for c in ("vehicle", "pedestrian", "cyclist")},
                  flush=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":  # run as a script: its folder is on sys.path, so the two modules beside it import
    main(Path(sys.argv[1]), sys.argv[2:])
