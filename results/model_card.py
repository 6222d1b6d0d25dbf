"""Markdown tables of the model card from two `lef eval -o` files (LEF and the single-frame baseline).

    python results/model_card.py results/eval_lef.json results/eval_single.json > results/model_card.md
"""

from __future__ import annotations

import json
import sys


def cell(lef: dict, base: dict, key: str) -> str:
    a, b = lef.get(key), base.get(key)
    if a is None or b is None:
        return "–"
    return f"{100 * a:.1f} / {100 * b:.1f}"


def table(title: str, rows: list[tuple[str, dict, dict]]) -> str:
    out = [f"**{title}** (LEF / single frame, %)", "",
           "| | LEVEL_1 3D AP | LEVEL_1 3D APH | LEVEL_2 3D AP | LEVEL_2 3D APH | LEVEL_2 BEV AP | GT (L2) |",
           "|---|---|---|---|---|---|---|"]
    for name, lef, base in rows:
        l1, l2 = lef.get("LEVEL_1", {}), lef.get("LEVEL_2", {})
        b1, b2 = base.get("LEVEL_1", {}), base.get("LEVEL_2", {})
        cells = [cell(l1, b1, "ap_3d"), cell(l1, b1, "aph_3d"), cell(l2, b2, "ap_3d"), cell(l2, b2, "aph_3d"),
                 cell(l2, b2, "ap_bev")]
        out.append(f"| {name} | {' | '.join(cells)} | {l2.get('num_gt', 0)} |")
    return "\n".join(out) + "\n"


def main(lef_path: str, base_path: str) -> None:
    lef, base = (json.load(open(p))["results"] for p in (lef_path, base_path))
    classes = [(n, lef["classes"][n], base["classes"][n]) for n in lef["classes"]]
    print(table("By class", classes))
    for kind in ("size", "speed", "range"):
        rows = []
        for cls, buckets in lef["breakdowns"][kind].items():
            for bucket, levels in buckets.items():
                rows.append((f"{cls} {bucket}", levels, base["breakdowns"][kind][cls][bucket]))
        print(table(f"By {kind}", rows))


if __name__ == "__main__":
    main(*sys.argv[1:3])
