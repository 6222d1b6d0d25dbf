"""`lef card`: the model card's Markdown tables from two `lef eval -o` files (LEF and the single-frame
baseline): by class, then by size, speed, range and heading (a breakdown missing from either file, as in
an evaluation from before it existed, is left out)."""

from __future__ import annotations

import json
from pathlib import Path

from lef_runtime.errors import InputError
from lef_sim.metrics import BREAKDOWNS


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


def card_tables(lef_path: str | Path, base_path: str | Path) -> str:
    """The tables as Markdown; InputError names a file that is not a `lef eval` result."""
    results = []
    for path in (lef_path, base_path):
        try:
            results.append(json.loads(Path(path).read_text())["results"])
        except (OSError, ValueError, KeyError) as error:
            raise InputError(str(path), "a JSON file written by `lef eval -o`",
                             type(error).__name__) from None
    lef, base = results
    parts = [table("By class", [(n, lef["classes"][n], base["classes"][n]) for n in lef["classes"]])]
    for kind in BREAKDOWNS:
        if kind not in lef["breakdowns"] or kind not in base["breakdowns"]:
            continue
        rows = []
        for cls, buckets in lef["breakdowns"][kind].items():
            for bucket, levels in buckets.items():
                rows.append((f"{cls} {bucket}", levels, base["breakdowns"][kind][cls][bucket]))
        parts.append(table(f"By {kind}", rows))
    return "\n".join(parts)
