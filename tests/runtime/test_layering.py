"""The packages' layering: one chain, lef_runtime <- lef_sim <- lef_model <- lef_export <- lef_tools, each
importing only the packages before it; the runtime an integrator ships stands alone, and no modules
import each other in a circle (every import statement counts, those inside functions and type-only ones
included)."""

from __future__ import annotations

import ast
import graphlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {"lef_runtime": ROOT / "runtime", "lef_sim": ROOT / "sim", "lef_model": ROOT / "model_src",
            "lef_export": ROOT / "export", "lef_tools": ROOT / "tools"}  # in the chain's order
CHAIN = list(PACKAGES)


def project_modules() -> dict[str, Path]:
    modules = {}
    for package, parent in PACKAGES.items():
        for path in sorted((parent / package).rglob("*.py")):
            parts = path.relative_to(parent).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            modules[name] = path
    return modules


def imported_names(name: str, path: Path) -> set[str]:
    """The modules named by each import statement in the file, relative ones resolved."""
    is_package = path.name == "__init__.py"
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".")
                anchor = anchor[:len(anchor) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, base] if base else anchor)
            names.add(base)
            names.update(f"{base}.{alias.name}" for alias in node.names)  # `from pkg import module`
    return names


def import_graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {name: {m for m in imported_names(name, path) if m in modules and m != name}
            for name, path in modules.items()}


def test_no_module_imports_itself_through_others():
    graph = import_graph()
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as cycle:
        pytest.fail(f"import cycle: {' -> '.join(cycle.args[1])}")


def test_every_import_points_down_the_chain():
    """A module imports its own package and those before it in CHAIN: nothing upward, lazily or not."""
    modules = project_modules()
    upward = []
    for name, path in modules.items():
        rank = CHAIN.index(name.split(".")[0])
        for target in imported_names(name, path):
            top = target.split(".")[0]
            if top in CHAIN and CHAIN.index(top) > rank:
                upward.append(f"{path.relative_to(ROOT)} imports {target}")
    assert not upward, "\n".join(sorted(set(upward)))


# what lef-runtime's own distribution does not install (its pyproject.toml lists numpy, onnxruntime and mcap)
FOREIGN_TO_THE_RUNTIME = ("lef_sim", "lef_tools", "lef_model", "lef_export", "torch", "onnx", "scipy",
                          "matplotlib", "tqdm", "shapely")


def test_the_runtime_names_nothing_of_the_tools_the_model_the_export_or_torch():
    modules = project_modules()
    for name, path in modules.items():
        if name.split(".")[0] != "lef_runtime":
            continue
        foreign = {m for m in imported_names(name, path)
                   if m.split(".")[0] in FOREIGN_TO_THE_RUNTIME}
        assert not foreign, f"{path.relative_to(ROOT)} imports {sorted(foreign)}"


PROBE = """
import sys
import numpy as np
from lef_runtime import Detector
detector = Detector()
rng = np.random.default_rng(0)
for t in range(3):
    points = np.concatenate([rng.uniform(-40, 40, (20000, 2)), rng.uniform(-1.5, 2.0, (20000, 1)),
                             rng.uniform(0, 1, (20000, 1))], axis=1).astype(np.float32)
    detections = detector.step(points, np.eye(4), 0.1 * t)
d = detections.diagnostics
assert d.pillars > 1000 and d.history_size > 0, d
loaded = sorted({m.split(".")[0] for m in sys.modules})
print(",".join(loaded))
"""


def test_stepping_a_detector_loads_none_of_the_tools_or_their_libraries():
    """What an integrator runs, `import lef_runtime` and `Detector.step`, loads the runtime's own
    dependencies alone: none of the tools, the model, the export, torch, scipy, matplotlib or tqdm."""
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    loaded = set(done.stdout.strip().splitlines()[-1].split(","))
    assert "lef_runtime" in loaded and "onnxruntime" in loaded
    unwanted = {"lef_sim", "lef_tools", "lef_model", "lef_export", "torch", "scipy", "matplotlib",
                "tqdm"} & loaded
    assert not unwanted, f"stepping a Detector loaded {sorted(unwanted)}"
