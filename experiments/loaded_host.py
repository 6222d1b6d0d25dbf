"""The Detector loop with onnxruntime's idle threads spinning or sleeping, on a quiet and a loaded host:
python experiments/loaded_host.py [--model MODEL.onnx] [--frames 20] [--rounds 2] [--load 2]

Two Detectors on the same model, idle onnxruntime threads spinning (onnxruntime's default) in one
and sleeping (OnnxBackend's default) in the other, step the standard bench sequence in turn (which
goes first alternates), each feeding back its own state. The loop runs once as the host is, then
again while `--load` single-threaded processes multiply 512 x 512 matrices without pause (another
workload sharing the CPU, as on a robot's computer). Prints the per-stage p50 / p90 in ms of each
setting in each condition.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np
from lef_runtime.detector import BUNDLED_MODEL, Detector
from lef_tools.bench import standard_frames

LOAD = "import numpy as np\na = np.ones((512, 512), np.float32)\nwhile True:\n    a @ a\n"
SETTINGS = {"spinning": True, "sleeping": False}


def in_turn(model: str, frames: list, rounds: int, warmup: int = 3) -> dict[str, dict[str, list[float]]]:
    """{setting: {stage: [ms per timed frame]}} with the two Detectors stepped in turn."""
    detectors = {name: Detector(model, threads=2, spin=spin) for name, spin in SETTINGS.items()}
    samples: dict[str, dict[str, list[float]]] = {name: {} for name in SETTINGS}
    for r in range(rounds):
        for name in detectors:
            detectors[name].reset()
        for i, frame in enumerate(frames):
            for name in list(detectors)[:: 1 if (i + r) % 2 == 0 else -1]:
                latency = detectors[name].step(*frame).diagnostics.latency_ms
                if i >= warmup:
                    for stage, ms in latency.items():
                        samples[name].setdefault(stage, []).append(ms)
    return samples


def report(title: str, samples: dict[str, dict[str, list[float]]]) -> None:
    print(title)
    for name, stages in samples.items():
        cells = ", ".join(f"{stage} {np.percentile(v, 50):.1f} / {np.percentile(v, 90):.1f}"
                          for stage, v in stages.items())
        print(f"  {name:9s} {cells}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(BUNDLED_MODEL))
    parser.add_argument("--frames", type=int, default=20, help="timed frames per round (after 3 warm-up)")
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--load", type=int, default=2, help="competing single-threaded processes")
    args = parser.parse_args()
    frames = standard_frames(args.frames + 3)
    report("quiet (the host as it is), p50 / p90 ms", in_turn(args.model, frames, args.rounds))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    load = [subprocess.Popen([sys.executable, "-c", LOAD], env=env) for _ in range(args.load)]
    try:
        samples = in_turn(args.model, frames, args.rounds)
        report(f"loaded ({args.load} competing processes), p50 / p90 ms", samples)
    finally:
        for process in load:
            process.kill()
            process.wait()


if __name__ == "__main__":
    main()
