"""`lef train` in a named world made for one experiment: the clutter world with some densities changed.
    python experiments/train_world.py NAME FIELD=VALUE,FIELD=VALUE [lef train options]
e.g. `nobikes bicycle_racks_per_100m=0,motorcycles_per_100m=0`. The run's config names the world NAME,
which only this script knows: score its export with `lef eval` (the validation or clutter world)."""

from __future__ import annotations

import dataclasses
import sys

from lef_tools import sim_config
from lef_tools.cli import main

if __name__ == "__main__":
    name, changes = sys.argv[1], dict(kv.split("=") for kv in sys.argv[2].split(","))
    sim_config.WORLDS[name] = dataclasses.replace(sim_config.WORLDS["clutter"],
                                                  **{k: float(v) for k, v in changes.items()})
    sys.exit(main(["train", "--world", name, *sys.argv[3:]]))
