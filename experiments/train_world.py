"""`lef train` in a named world made for one experiment: a named world (the clutter world unless NAME says
@BASE) with some densities changed.
    python experiments/train_world.py NAME[@BASE] FIELD=VALUE,FIELD=VALUE [lef train options]
e.g. `nobikes bicycle_racks_per_100m=0,motorcycles_per_100m=0` or `canopies@foliage shrubs_per_100m=0`.
The run's config names the world NAME, which only this script knows: score its export with `lef eval`
(in a named world)."""

from __future__ import annotations

import dataclasses
import sys

from lef_sim import sim_config
from lef_tools.cli import main

if __name__ == "__main__":
    name, _, base = sys.argv[1].partition("@")
    changes = dict(kv.split("=") for kv in sys.argv[2].split(","))
    sim_config.WORLDS[name] = dataclasses.replace(sim_config.WORLDS[base or "clutter"],
                                                  **{k: float(v) for k, v in changes.items()})
    sys.exit(main(["train", "--world", name, *sys.argv[3:]]))
