"""`lef card`: the model card of the shipped pair (the bundled LEF graph and the single-frame baseline),
generated from the files that measured it: the two `lef eval -o` results on the held-out seeds, the two
`lef eval-real -o` results, `lef bench --json` (with its fp16 and int8 variants) and the accuracy guard's
record. Every figure in the card is read from one of them, and the card names the command that wrote each.
A breakdown missing from either evaluation (one from before it existed) is left out."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from lef_runtime.errors import InputError
from lef_sim.metrics import BREAKDOWNS

CLASSES = ("vehicle", "pedestrian", "cyclist")
# the files `lef card` reads, under --results, and the commands that write them
SOURCES = {
    "eval_lef": ("eval_lef.json", "lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 "
                 "-o results/eval_lef.json"),
    "eval_single": ("eval_single.json", "lef eval --checkpoint model_src/lef_model/weights/lef_single.pt "
                    "--seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 -o results/eval_single.json"),
    "real_lef": ("eval_real_lef.json", "lef eval-real --data ../shared/data/real --threads 1 "
                 "-o results/eval_real_lef.json --png-dir results/real_bev"),
    "real_single": ("eval_real_single.json", "lef eval-real --data ../shared/data/real --threads 1 --model "
                    "SINGLE.onnx -o results/eval_real_single.json"),
    "bench": ("bench.json", "lef bench --frames 20 --warmup 3 --json > results/bench.json"),
    "variants": ("bench_variants.json", "lef bench --frames 20 --warmup 3 --variants --variants-ap "
                 "--variants-dir /tmp/bench/variants --json > results/bench_variants.json"),
    "guard_lef": ("guard/lef.json", "results/guard/README.md"),
    "guard_single": ("guard/single.json", "results/guard/README.md"),
}
INTRO = """\
LEF (Late-to-Early temporal Fusion, He et al., IROS 2023) for CPUs: one stateless per-frame ONNX graph
whose foreground state the runtime feeds back frame after frame, beside the single-frame model of the
same backbone at the same training budget. Both were trained in this project's simulated LiDAR world
(docs/architecture.md), never on real data. The recipe, as it ran: the release before them (about 15.5
hours on 2 CPU cores: `bash experiments/train_shipped.sh && bash experiments/train_ax3.sh`), then the
real-time graph (docs/performance.md, "Real time"), 15,000 steps more for each model: the LEF by `bash
experiments/train_realtime.sh`, `train_realtime3.sh` and `train_realtime5.sh` (about 4.7 hours of one
core), the single-frame model by `bash experiments/train_single_rt5.sh` (about 3.7 hours of one core,
beside the LEF), then `lef ship` of each (which writes config.SHIP_DEFAULTS: the IoU alpha and the
capacities, 16,384 pillars, 6,144 / 2,048 / 1,024 tokens at strides 2 / 4 / 8 and 6,144 diffusion cells,
from the 12,288 / 4,096 / 2,048 / 1,024 / 4,096 they trained with: `bash experiments/capacity_headroom.sh`
measures what each one buys) and `bash experiments/ship_realtime.sh` (export, golden fixtures, every file
this card is made from).

**Intended use.** 3D boxes of vehicles, pedestrians and cyclists within ±51.2 m of a LiDAR on a vehicle,
at 10 Hz, on a CPU. **Limits.** The real frames below are few (8 sweeps, 25 vehicles) and show that
the simulated figures do not carry over: phantom pedestrians and cyclists on poles, trunks and hedges
are the rule (#36). The model never saw rain, snow or a sensor mounted other than upright on a car."""
TRIED = """\
## What we tried

The history of each change, its measurements and what was not shipped (the dense stride-2 head, smaller
diffusion kernels, turned crops, other heading encodings, the clutter world and a random intensity
response in training) is in docs/performance.md, docs/real_sweeps.md and the git history of this file."""


def _load(folder: Path, key: str) -> dict:
    name, command = SOURCES[key]
    path = folder / name
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise InputError(str(path), f"the file that `{command}` writes", type(error).__name__) from None


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.1f}"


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


def card_tables(lef: dict, base: dict) -> str:
    """The simulated tables: by class, then by each breakdown both results have."""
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


def _models(root: Path) -> str:
    rows = ["| model | file | sha256 | size |", "|---|---|---|---|"]
    for name, path in (("LEF", "runtime/lef_runtime/models/lef.onnx"),
                       ("LEF weights", "model_src/lef_model/weights/lef.pt"),
                       ("single frame weights", "model_src/lef_model/weights/lef_single.pt")):
        file = root / path
        if file.is_file():
            digest = hashlib.sha256(file.read_bytes()).hexdigest()[:16]
            rows.append(f"| {name} | `{path}` | `{digest}…` | {file.stat().st_size / 2**20:.1f} MiB |")
    return "\n".join(rows)


def _headline(lef: dict, base: dict) -> str:
    def ap(results: dict, cls: str) -> float:
        return results["classes"][cls]["LEVEL_1"]["ap_3d"]

    def large(results: dict) -> float | None:
        return results.get("breakdowns", {}).get("size", {}).get("vehicle", {}).get("large", {}) \
            .get("LEVEL_1", {}).get("ap_3d")

    rows = ["| LEVEL_1 3D AP, % | LEF | single frame | LEF − single | objects |",
            "|---|---|---|---|---|"]
    for cls in CLASSES:
        a, b = ap(lef, cls), ap(base, cls)
        rows.append(f"| {cls} | {_pct(a)} | {_pct(b)} | {100 * (a - b):+.1f} | "
                    f"{lef['classes'][cls]['LEVEL_1']['num_gt']} |")
    a, b = large(lef), large(base)
    if a is not None and b is not None:
        n = lef["breakdowns"]["size"]["vehicle"]["large"]["LEVEL_1"]["num_gt"]
        rows.append(f"| vehicles over 7 m | {_pct(a)} | {_pct(b)} | {100 * (a - b):+.1f} | {n} |")
    return "\n".join(rows)


def _real(lef: dict, base: dict) -> str:
    out = ["| frames | class | objects | lenient BEV AP, LEF / single (%) | lenient 3D AP, LEF / single "
           "(%) |", "|---|---|---|---|---|"]
    for where, a, b in [("all", lef["all"], base["all"])] + [
            (name, lef["by_dataset"][name], base["by_dataset"].get(name, {})) for name in lef["by_dataset"]]:
        for cls in CLASSES:
            x, y = a.get(cls, {}), b.get(cls, {})
            if not x.get("objects_level_2"):
                continue
            out.append(f"| {where} | {cls} | {x['objects_level_2']} | "
                       f"{_pct(x.get('lenient_ap_bev_level_2'))} / {_pct(y.get('lenient_ap_bev_level_2'))} | "
                       f"{_pct(x.get('lenient_ap_3d_level_2'))} / {_pct(y.get('lenient_ap_3d_level_2'))} |")
    lenient = lef["settings"].get("lenient_iou", ())
    iou = ", ".join(f"{c} {v:g}" for c, v in zip(CLASSES, lenient, strict=False))
    out += ["", f"Lenient IoU: {iou}. Boxes at the model's default thresholds, and how many lie within 2 m "
            "of a labelled object of their class, of another class, or of none (phantoms; KITTI counted "
            "inside the camera's view):", "",
            "| class | LEF boxes | near their class | phantoms per frame | single-frame boxes | phantoms per "
            "frame |", "|---|---|---|---|---|---|"]
    for cls in CLASSES:
        x, y = lef["phantoms"]["all"][cls], base["phantoms"]["all"][cls]
        out.append(f"| {cls} | {x['boxes']} | {x['near_own']} | {x['phantoms_per_frame']:.2f} | "
                   f"{y['boxes']} | {y['phantoms_per_frame']:.2f} |")
    return "\n".join(out)


def _speed(bench: dict) -> str:
    m, d = bench["machine"], bench["detector"]
    lat = d["latency_ms"]
    out = [f"On {m['cpu']} ({m['cpus_usable']} cores usable, load average {m['load_average_1m']:.2f} when "
           f"it started), onnxruntime {m['onnxruntime']} at {m['threads']} threads, {d['frames']} simulated "
           f"frames of {d['points_per_frame']:,.0f} points and {d['pillars_per_frame']:,.0f} pillars (after "
           f"{d['warmup']} untimed), `Detector.step`:", "",
           "| stage | p50 ms | p90 ms |", "|---|---|---|"]
    out += [f"| {stage} | {lat[stage]['p50']:.1f} | {lat[stage]['p90']:.1f} |" for stage in lat]
    out += ["", f"{d['fps']:.1f} frames per second; {d['history_tokens_per_step']:.0f} history tokens a "
            f"step; peak resident memory {d.get('peak_rss_mib', 0):.0f} MiB. The host's speed varies by up "
            "to 3× from hour to hour: compare graphs only alternating in one run (`lef bench --against`)."]
    return "\n".join(out)


def _variants(bench: dict) -> str:
    variants = bench["variants"]["variants"]
    base = variants["fp32"]["loop"]["latency_ms"]["graph"]["p50"]
    out = ["| graph | file MiB | graph p50 against fp32, same run | LEVEL_1 3D AP vehicle / pedestrian / "
           "cyclist, % |", "|---|---|---|---|"]
    for name, v in variants.items():
        if "skipped" in v:
            out.append(f"| {name} | – | – | skipped: {v['skipped'][:80]} |")
            continue
        ap = v.get("ap") or {}
        aps = " / ".join(_pct(ap.get(c, {}).get("LEVEL_1", {}).get("ap_3d")) for c in CLASSES)
        ratio = v["loop"]["latency_ms"]["graph"]["p50"] / base
        out.append(f"| {name} | {v['file_mib']:.1f} | {ratio:.2f}× | {aps} |")
    return "\n".join(out)


def _guard(lef: dict, single: dict) -> str:
    rows = ["| model | " + " | ".join(CLASSES) + " |", "|---|---|---|---|"]
    for name, g in (("LEF", lef), ("single frame", single)):
        levels = [g["results"]["classes"][c]["LEVEL_1"] for c in CLASSES]
        rows.append(f"| {name} | " + " | ".join(f"{_pct(m['ap_3d'])} ({m['num_gt']})" for m in levels) + " |")
    return "\n".join(rows)


def model_card(results: str | Path = "results", root: str | Path = ".") -> str:
    """The model card as Markdown; InputError names a missing or unreadable source file."""
    folder, root = Path(results), Path(root)
    f = {key: _load(folder, key) for key in SOURCES}
    lef, base = f["eval_lef"]["results"], f["eval_single"]["results"]
    settings = f["eval_lef"]["settings"]
    seeds = settings.get("seeds", [])
    seed_text = f"{seeds[0]}–{seeds[-1]}" if seeds else "?"
    src = {key: f"`{command}`" for key, (_, command) in SOURCES.items()}
    return "\n".join([
        "# Model card: the bundled LEF graph and the single-frame baseline", "",
        "<!-- generated by `lef card -o results/model_card.md` from the files it names: do not edit -->", "",
        INTRO, "", "## The files", "", _models(root), "",
        "## Accuracy on held-out simulated sequences", "",
        f"Validation seeds {seed_text} × {settings.get('frames', '?')} frames, never trained on; boxes above "
        f"0.05; NMS at {settings.get('nms_iou')}; one onnxruntime thread. LEF: {src['eval_lef']}; single "
        f"frame: {src['eval_single']}.", "", _headline(lef, base), "", card_tables(lef, base),
        "## Real frames", "",
        "The labelled real sweeps in ../shared/data/real (KITTI, nuScenes, Argoverse 2). "
        f"LEF: {src['real_lef']}; single frame: {src['real_single']} (SINGLE.onnx: `lef export` of "
        "lef_single.pt).", "",
        _real(f["real_lef"], f["real_single"]), "",
        "A picture of each frame, LEF's boxes over the points and the labels, each phantom marked: "
        "results/real_bev/ (the `--png-dir` of the LEF command above).", "",
        "## Speed and memory", "", f"{src['bench']}.", "", _speed(f["bench"]), "",
        "## fp16 and int8", "",
        f"{src['variants']} (the AP on the card's seeds; fp16 and int8 keep the nodes they cannot hold in "
        "fp32: docs/performance.md).", "", _variants(f["variants"]), "",
        "## The accuracy guard", "",
        "`tests/golden/test_accuracy_guard.py` reruns these evaluations (seeds 0–1 × 20 frames, one thread) "
        "and fails when a shipped model's LEVEL_1 3D AP falls more than 1 AP below this record "
        "(results/guard/README.md). LEVEL_1 3D AP, % (objects):", "",
        _guard(f["guard_lef"], f["guard_single"]), "", TRIED, ""])
