"""How far the shipped graph's runs spread on onnxruntime's intra-op threads (docs/reliability.md).

Runs the runtime loop over the golden sequence (golden/, 20 frames, state fed back) RUNS times on THREADS
intra-op threads, each against the PyTorch reference's recorded outputs, and prints each run's worst
differences, how many distinct final states the runs ended in, and the worst over all runs.
    python experiments/thread_determinism.py RUNS THREADS
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "golden"))
from lef_runtime.backend import OnnxBackend, RecordingBackend  # noqa: E402
from lef_runtime.detector import Detector  # noqa: E402
from lef_sim.parity import output_differences  # noqa: E402
from make_golden import MODEL, load_fixture  # noqa: E402


def main(runs: int, threads: int) -> None:
    fixture = load_fixture()
    worst_runs, finals = [], set()
    for run in range(runs):
        backend = RecordingBackend(OnnxBackend(MODEL, threads=threads), copy=False)
        detector = Detector(backend)
        worst: dict[str, float] = {}
        for i, (points, pose, t) in enumerate(zip(fixture["points"], fixture["poses"], fixture["timestamps"],
                                                  strict=True)):
            detector.step(points, pose, float(t))
            for name, diff in output_differences(backend.outputs[-1], fixture["outputs"][i]).items():
                worst[name] = max(worst.get(name, 0.0), diff)
        finals.add(b"".join(value.tobytes() for value in detector.state.history.values()))
        worst_runs.append(worst)
        print(f"run {run}: " + ", ".join(f"{k} {v:.3g}" for k, v in worst.items()), flush=True)
    print(f"{threads} threads, {runs} runs: {len(finals)} distinct final states")
    worst_all = {k: max(w[k] for w in worst_runs) for k in worst_runs[0]}
    print("worst over the runs: " + ", ".join(f"{k} {v:.3g}" for k, v in worst_all.items()))


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))
