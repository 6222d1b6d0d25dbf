"""One JSON of what each run's `lef eval -o` (eval.json or eval_lef.json) and `lef eval-real -o`
(eval_real.json or eval_real_lef.json) files say: LEVEL_1 3D AP on the simulated seeds (and of the
vehicles over 7 m), and on the real
frames the lenient vehicle BEV AP and the boxes near an object of their class, of another, of none.
    python experiments/summarise_runs.py OUT.json [--sim FILE] NAME=FOLDER ...
With --sim FILE, each folder's FILE is the simulated evaluation and the real frames are left out.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

CLASSES = ("vehicle", "pedestrian", "cyclist")


def _first(folder: Path, *names: str) -> dict:
    for name in names:
        if (folder / name).is_file():
            return json.loads((folder / name).read_text())
    raise FileNotFoundError(f"none of {names} in {folder}")


def summary(folder: Path, sim_file: str | None = None) -> dict:
    sim = _first(folder, *((sim_file,) if sim_file else ("eval.json", "eval_lef.json")))
    classes = sim["results"]["classes"]
    large = sim["results"]["breakdowns"]["size"]["vehicle"]["large"]
    report = {"simulated": {"settings": {k: sim["settings"].get(k) for k in ("seeds", "frames", "world")},
                            **{c: {"ap_3d_level_1": classes[c]["LEVEL_1"]["ap_3d"],
                                   "objects": classes[c]["LEVEL_1"]["num_gt"]} for c in CLASSES},
                            "vehicle_over_7m": {key: large["LEVEL_1"][key] for key in ("ap_3d", "num_gt")}}}
    if sim_file is None:
        real = _first(folder, "eval_real.json", "eval_real_lef.json")
        report["real"] = {"vehicle_lenient_ap_bev": real["all"]["vehicle"]["lenient_ap_bev_level_2"],
                          "frames": len(real["phantoms"]["per_frame"]), "boxes": real["phantoms"]["all"]}
    return report


def main(out: Path, runs: dict[str, str], sim_file: str | None = None) -> None:
    report = {name: summary(Path(folder), sim_file) for name, folder in runs.items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    for name, r in report.items():
        sim = r["simulated"]
        line = (f"{name:<10}" + " ".join(f"{c} {100 * sim[c]['ap_3d_level_1']:.1f}" for c in CLASSES)
                + f" (> 7 m {100 * sim['vehicle_over_7m']['ap_3d']:.1f})")
        if "real" in r:
            line += (f" | real vehicle BEV {100 * r['real']['vehicle_lenient_ap_bev']:.1f} | "
                     + " ".join(f"{c} {b['near_own']}/{b['boxes']} near, {b['phantoms_per_frame']:.2f} "
                                "phantoms/frame" for c, b in r["real"]["boxes"].items()))
        print(line)


if __name__ == "__main__":
    args = sys.argv[2:]
    sim_file = None
    if args[:1] == ["--sim"]:
        sim_file, args = args[1], args[2:]
    main(Path(sys.argv[1]), dict(arg.split("=", 1) for arg in args), sim_file)
