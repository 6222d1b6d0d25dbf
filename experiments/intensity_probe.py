"""How much the bundled model's real-frame boxes hang on the absolute intensity (docs/real_sweeps.md,
"Intensity"): every labelled real frame run with its intensity (in [0, 1]) as read, set to 0, set to 0.1,
halved, doubled (clipped at 1) and raised to the powers 0.5 and 2, then scored by `lef eval-real`'s
`evaluate_real`.

    python experiments/intensity_probe.py OUT.json [MODEL.onnx]
Prints, per change, the lenient vehicle BEV AP and per class the boxes, those near their class and the
phantoms; also the intensity quantiles of each real frame and of a simulated validation frame.
"""

import json
import sys
from functools import partial

import numpy as np
from lef_sim.sim import simulate_sequence
from lef_tools.real_eval import evaluate_real, real_frames

ROOT = "../shared/data/real"
CHANGES = {
    "as read": lambda i: i,
    "zero": np.zeros_like,
    "0.1": lambda i: np.full_like(i, 0.1),
    "halved": lambda i: i * 0.5,
    "doubled": lambda i: np.clip(i * 2, 0, 1),
    "power 0.5": lambda i: i**0.5,
    "power 2": lambda i: i**2,
}


def unit(intensity: np.ndarray) -> np.ndarray:
    """The intensity in [0, 1], as the runtime maps a 0..255 one."""
    i = intensity.astype(np.float64)
    return i / 255.0 if i.max() > 1.001 else i


def changed(points: np.ndarray, change) -> np.ndarray:
    out = points.copy()
    out[:, 3] = change(unit(points[:, 3])).astype(np.float32)
    return out


def main(out: str, model: str | None = None) -> None:
    quantiles = {f.name: np.quantile(unit(f.points[:, 3]), [0.1, 0.5, 0.9]).round(3).tolist()
                 for f in real_frames(ROOT)}
    sim = simulate_sequence(7, 1).frames[0].points[:, 3]
    quantiles["simulated seed 7"] = np.quantile(sim, [0.1, 0.5, 0.9]).round(3).tolist()
    report = {"quantiles_10_50_90": quantiles, "changes": {}}
    for name, change in CHANGES.items():
        real = evaluate_real(ROOT, model, threads=1, change_points=partial(changed, change=change))
        ap, total = real["all"]["vehicle"]["lenient_ap_bev_level_2"], real["phantoms"]["all"]
        report["changes"][name] = {"vehicle_lenient_ap_bev": ap, "boxes": total}
        counts = [f"{c} {v['boxes']} boxes, {v['near_own']} near, {v['phantoms']} phantoms"
                  for c, v in total.items()]
        print(f"{name:<10} vehicle BEV AP {100 * ap:5.1f}  " + "  ".join(counts))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
