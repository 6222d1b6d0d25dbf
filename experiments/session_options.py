"""The bundled graph on the bench frame under other onnxruntime settings (docs/performance.md).

Times one graph run of the bench frame (simulated validation sequence 7, frame 11, after the Detector
loop has fed it 11 frames of state) in alternating rounds under each setting: the runtime's (2
intra-op threads, sequential, idle threads sleep), one thread, spinning idle threads, and onnxruntime's
parallel executor (independent branches on inter-op threads).
    python experiments/session_options.py [ROUNDS]   (ROUNDS defaults to 4)
"""

from __future__ import annotations

import sys

import numpy as np
import onnxruntime as ort
from lef_runtime.backend import session_options
from lef_tools.bench import BUNDLED_MODEL
from speed_model import RUNS_PER_ROUND, alternate, bench_frame  # this folder's script


def settings() -> dict[str, ort.SessionOptions]:
    parallel = {}
    for intra in (1, 2):
        options = session_options(intra)
        options.execution_mode = ort.ExecutionMode.ORT_PARALLEL
        options.inter_op_num_threads = 2
        parallel[f"parallel executor, 2 inter-op x {intra} intra-op threads"] = options
    return {"the runtime's: 2 threads, sequential, idle threads sleep": session_options(2),
            "1 thread": session_options(1),
            "2 threads, idle threads spin": session_options(2, spin=True), **parallel}


def main(rounds: int) -> None:
    frame = bench_frame()
    sessions = {name: ort.InferenceSession(str(BUNDLED_MODEL), options, providers=["CPUExecutionProvider"])
                for name, options in settings().items()}
    times = alternate(sessions, dict.fromkeys(sessions, frame), rounds)
    base = float(np.median(next(iter(times.values()))))
    print(f"{rounds} rounds of {RUNS_PER_ROUND} runs, graph p50 ms and ratio to the runtime's setting:")
    for name, t in times.items():
        print(f"{1000 * float(np.median(t)):7.1f} ms  {float(np.median(t)) / base:.2f}  {name}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4)
