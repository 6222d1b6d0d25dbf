"""Reliability: damaged model files and recordings give clear errors, faults are reported, results are
deterministic across runs, threads and a process restart, and a long run keeps memory and state bounded.

Everything runs the small LEF model exported to real ONNX (conftest `small_onnx`) on real onnxruntime.
With random weights no token passes the foreground threshold, so the history would stay empty;
`history_onnx` lowers that one graph constant so the recurrent state is full and the checks bite.
The damaged files come from `make_corrupt_corpus`.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import make_corrupt_corpus as corpus
import numpy as np
import onnx
import pytest
from lef_export.seal import seal
from lef_runtime.contract import CONTRACT_VERSION, ModelMetadata
from lef_runtime.detector import Detections, Detector, DetectorState
from lef_runtime.errors import ContractVersionError, GraphSpecError, ModelLoadError
from lef_runtime.geometry import yaw_pose
from lef_runtime.io.readers import open_recording
from lef_sim.sim import SimConfig, iter_sequence
from lef_tools.cli import main
from mcap.writer import CompressionType
from onnx import numpy_helper

SIM = SimConfig(beams=16, azimuth_steps=360, max_range=15.0)  # ~3k points a sweep: quick frames


@pytest.fixture(scope="module")
def history_onnx(small_onnx, tmp_path_factory) -> Path:
    """small_onnx with its foreground threshold constants set to -0.5: every valid token joins the history
    (and seeds voxel diffusion, which compares against the same threshold)."""
    proto = onnx.load(str(small_onnx))
    threshold = ModelMetadata.from_props({p.key: p.value for p in proto.metadata_props}).foreground_threshold
    inits = {i.name: i for i in proto.graph.initializer}
    hits = [inits[name] for node in proto.graph.node if node.op_type == "Greater" for name in node.input
            if name in inits and numpy_helper.to_array(inits[name]).shape == ()
            and np.isclose(numpy_helper.to_array(inits[name]), threshold)]
    assert hits, "expected a Greater against the foreground threshold"
    for hit in hits:
        hit.CopyFrom(numpy_helper.from_array(np.array(-0.5, np.float32), hit.name))
    path = tmp_path_factory.mktemp("history") / "history.onnx"
    onnx.save(proto, str(path))
    seal(path)  # a deliberate edit: record the new checksum
    return path


@pytest.fixture(scope="module")
def sweeps() -> list[np.ndarray]:
    """Points of four small simulated sweeps (seed 3), reused cyclically by `drive`."""
    return [frame.points for frame in iter_sequence(3, 4, SIM)]


def drive(sweeps: list[np.ndarray], frames: range, lane: float = 0.0):
    """(points, pose, t) of frame i: sweep i mod len, 10 m/s forward with a slow turn, 10 Hz."""
    for i in frames:
        yield sweeps[i % len(sweeps)], yaw_pose(1.0 * i, lane, 0.01 * i), 0.1 * i


def fingerprint(detections: Detections, state: DetectorState) -> tuple[bytes, ...]:
    """The bytes of a frame's boxes, scores, labels and the next state: equal means bitwise equal."""
    return (detections.boxes.tobytes(), detections.scores.tobytes(), detections.labels.tobytes(),
            *(state.history[name].tobytes() for name in sorted(state.history)),
            np.asarray(state.pose).tobytes(), repr(state.timestamp).encode(),
            bytes([state.frames_since_reset]))


def run_sequence(model: Path, frames) -> list[tuple[bytes, ...]]:
    detector = Detector(model, score_threshold=0.0)
    out = []
    for points, pose, t in frames:
        detections = detector.step(points, pose, t)
        out.append(fingerprint(detections, detector.state))
    return out


def test_history_model_really_carries_state_and_boxes(history_onnx, sweeps):
    """The test model keeps history tokens from frame to frame and returns boxes, so the checks below bite."""
    detector = Detector(history_onnx, score_threshold=0.0)
    results = [detector.step(*frame) for frame in drive(sweeps, range(3))]
    assert results[0].diagnostics.history_size == 0
    assert all(r.diagnostics.history_size > 0 for r in results[1:])
    assert all(len(r.boxes) > 0 for r in results)


def test_same_sequence_gives_bitwise_identical_boxes_scores_and_state_in_two_detectors(history_onnx, sweeps):
    """Two Detectors fed the same 12 frames return the same bytes for boxes, scores, labels and state."""
    first = run_sequence(history_onnx, drive(sweeps, range(12)))
    second = run_sequence(history_onnx, drive(sweeps, range(12)))
    assert first == second


def test_two_detectors_in_two_threads_match_one_at_a_time(history_onnx, sweeps):
    """Two Detectors stepping two different sequences in two threads give what each gives alone."""
    sequences = [list(drive(sweeps, range(10))), list(drive(sweeps[::-1], range(5, 15), lane=3.0))]
    alone = [run_sequence(history_onnx, seq) for seq in sequences]
    assert alone[0] != alone[1]
    together: list = [None, None]
    failures: list[BaseException] = []

    def work(k: int) -> None:
        try:
            together[k] = run_sequence(history_onnx, sequences[k])
        except BaseException as error:  # noqa: BLE001 - re-raised in the main thread below
            failures.append(error)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    assert not failures and not any(thread.is_alive() for thread in threads)
    assert together == alone


RESUME = """
import json, sys
import numpy as np
from lef_runtime.detector import Detector, DetectorState
model, state, frames, out = sys.argv[1:5]
detector = Detector(model, score_threshold=0.0)
detector.restore(DetectorState.load(state))
data = np.load(frames)
results = {}
for i in range(len(data["timestamps"])):
    d = detector.step(data[f"points_{i}"], data["poses"][i], float(data["timestamps"][i]))
    s = detector.state
    results.update({f"boxes_{i}": d.boxes, f"scores_{i}": d.scores, f"labels_{i}": d.labels,
                    **{f"{name}_{i}": value for name, value in s.history.items()},
                    f"reset_{i}": np.array(d.diagnostics.reset)})
np.savez(out, **results)
print(json.dumps({"torch_imported": "torch" in sys.modules}))
"""


def test_state_saved_after_frame_k_and_restored_in_a_new_process_continues_exactly(history_onnx, sweeps,
                                                                                      tmp_path):
    """save() after frame 5, then load + restore in a fresh Python process: frames 6..13 are bit-exact."""
    frames = list(drive(sweeps, range(14)))
    k = 6
    detector = Detector(history_onnx, score_threshold=0.0)
    whole = []
    for i, frame in enumerate(frames):
        detections = detector.step(*frame)
        whole.append((detections, detector.state))
        if i == k - 1:
            detector.state.save(tmp_path / "state.npz")
    rest = frames[k:]
    np.savez(tmp_path / "frames.npz", timestamps=np.array([t for _, _, t in rest]),
             poses=np.stack([pose for _, pose, _ in rest]),
             **{f"points_{i}": points for i, (points, _, _) in enumerate(rest)})
    done = subprocess.run([sys.executable, "-c", RESUME, str(history_onnx), str(tmp_path / "state.npz"),
                           str(tmp_path / "frames.npz"), str(tmp_path / "out.npz")],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == {"torch_imported": False}
    resumed = np.load(tmp_path / "out.npz")
    for i, (detections, state) in enumerate(whole[k:]):
        assert not resumed[f"reset_{i}"]
        for name, value in (("boxes", detections.boxes), ("scores", detections.scores),
                            ("labels", detections.labels), *state.history.items()):
            assert resumed[f"{name}_{i}"].tobytes() == value.tobytes(), (i, name)


# --- model files ---------------------------------------------------------------------------------------


def model_cases(source: Path, out: Path) -> list[tuple[str, Path, type, list[str]]]:
    """(case, damaged file, error class, words the message must hold) for every refusal at load."""
    out.mkdir(parents=True, exist_ok=True)
    data = source.read_bytes()
    cases = [("missing", out / "absent.onnx", ModelLoadError, ["no such file"])]
    for offset in (0, 8, 1000, len(data) // 3, len(data) // 2, len(data) - 100, len(data) - 1):
        path = out / f"cut_{offset}.onnx"
        path.write_bytes(corpus.cut(data, offset))
        cases.append((f"cut at {offset}", path, ModelLoadError, ["onnxruntime cannot read it"]))
    for path in corpus.not_onnx_files(out / "not"):
        cases.append((f"not onnx: {path.stem}", path, ModelLoadError, ["onnxruntime cannot read it"]))
    cases.append(("contract version 99",
                  corpus.with_metadata(source, out / "v99.onnx", {"lef.contract_version": "99"}),
                  ContractVersionError, ["'99'", repr(CONTRACT_VERSION), "re-export"]))
    for field, value, tensor in (("max_boxes", 32, "boxes"), ("history_size", 128, "history_features"),
                                 ("max_pillars", 512, "points")):
        path = corpus.with_capacities(source, out / f"{field}.onnx", **{field: value})
        cases.append((f"{field} {value}", path, GraphSpecError, [repr(tensor), f"expected {value}"]))
    cases.append(("input renamed", corpus.with_renamed_input(source, out / "renamed.onnx", "dt", "delta_t"),
                  GraphSpecError, ["'dt'", "missing"]))
    return cases


def test_every_damaged_or_foreign_model_file_is_refused_at_load_with_a_clear_message(small_onnx, tmp_path):
    """Missing, cut, not ONNX, other contract version, other capacities, renamed input: a LefError naming
    the file and what is wrong, raised when the Detector is built."""
    for case, path, error, words in model_cases(small_onnx, tmp_path):
        with pytest.raises(error) as caught:
            Detector(path)
        message = str(caught.value)
        assert str(path) in message, case
        for word in words:
            assert word in message, (case, word, message)


LOAD_EACH = """
import json, sys
from lef_runtime.detector import Detector
from lef_runtime.errors import LefError
import numpy as np
points = np.random.default_rng(0).uniform(-6, 6, (500, 4)).astype(np.float32)
for path in sys.argv[1:]:
    try:
        detector = Detector(path)
    except LefError as error:
        print(json.dumps({"path": path, "outcome": type(error).__name__, "message": str(error)}), flush=True)
        continue
    try:
        detector.step(points, np.eye(4), 0.0)
        print(json.dumps({"path": path, "outcome": "ran"}), flush=True)
    except LefError as error:
        print(json.dumps({"path": path, "outcome": "step " + type(error).__name__, "message": str(error)}),
              flush=True)
"""


def load_in_a_child(paths: list[Path]) -> list[dict]:
    """Build a Detector on (and step once) each file in a separate process; its JSON line per file."""
    done = subprocess.run([sys.executable, "-c", LOAD_EACH, *map(str, paths)], capture_output=True, text=True,
                          timeout=170)
    assert done.returncode == 0, f"the loader crashed: {done.returncode} {done.stderr[-2000:]}"
    return [json.loads(line) for line in done.stdout.splitlines()]


def check_flipped_models(small_onnx: Path, out: Path, flips: int) -> list[dict]:
    made = [d for d in corpus.damage(small_onnx, out, cuts=0, flips=flips, seed=1) if d.kind == "flip"]
    outcomes = load_in_a_child([d.path for d in made])
    assert [o["path"] for o in outcomes] == [str(d.path) for d in made]
    for o in outcomes:  # the file checksum catches every flip: none may load and run
        assert o["outcome"] in ("ModelLoadError", "GraphSpecError", "ContractVersionError"), o
        assert o["path"] in o["message"], o
    return outcomes


def test_byte_flipped_model_files_never_crash_or_hang_and_refusals_name_the_file(small_onnx, tmp_path):
    """8 model copies with one inverted byte each: a separate process tries them all without crashing,
    within the timeout; every one is refused at load with a ModelError naming the file."""
    check_flipped_models(small_onnx, tmp_path, flips=8)


@pytest.mark.slow
def test_many_byte_flipped_model_files_never_crash_or_hang(small_onnx, tmp_path):
    """As above over 60 flipped copies."""
    outcomes = check_flipped_models(small_onnx, tmp_path, flips=60)
    print({o["outcome"]: sum(p["outcome"] == o["outcome"] for p in outcomes) for o in outcomes})


def test_a_byte_flipped_inside_the_weights_is_refused_at_load(small_onnx, tmp_path):
    """A copy whose largest weight tensor has one inverted byte is refused with a ModelError."""
    proto = onnx.load(str(small_onnx))
    raw = max((i.raw_data for i in proto.graph.initializer), key=len)
    data = small_onnx.read_bytes()
    offset = data.find(raw) + len(raw) // 2
    path = tmp_path / "flipped_weight.onnx"
    path.write_bytes(corpus.flip(data, offset))
    with pytest.raises(ModelLoadError):
        Detector(path)


# --- recordings ----------------------------------------------------------------------------------------


def records(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def detect(path: Path, model: Path, tmp_path: Path, capsys) -> tuple[int, dict | None, list[dict], str]:
    """`lef detect path --jsonl --json` in-process: exit code, summary (None on exit 1), records, stderr."""
    lines = tmp_path / "out.jsonl"
    lines.unlink(missing_ok=True)
    code = main(["detect", str(path), "-o", str(tmp_path / "out.mcap"), "--jsonl", str(lines),
                 "--model", str(model), "--json"])
    captured = capsys.readouterr()
    if code == 1:
        return code, None, [], captured.err
    return code, json.loads(captured.out), records(lines), captured.err


def check_damaged_recording(item: corpus.Damaged, source_frames: list, model: Path, tmp_path: Path,
                            capsys) -> int:
    """One damaged MCAP through `lef detect`: the contract of exit codes and records; returns the code."""
    code, summary, written, err = detect(item.path, model, tmp_path, capsys)
    assert code in (0, 1, 3), (item, code, err)
    if code == 1:
        assert err.startswith("lef detect: error: ") and str(item.path) in err, (item, err)
        assert err.count("\n") == 1, err  # one line, no traceback
        return code
    readable = list(open_recording(item.path).frames())
    assert len(written) == summary["frames_read"] == len(readable), item
    assert [r["frame"] for r in written] == [f.index for f in readable], item
    assert (code == 0) == summary["complete"], item
    if item.kind == "cut":
        assert code == 3 and not summary["reader"]["complete"], item
        # a cut loses the frames after it, never changes the ones before
        for got, want in zip(readable, source_frames, strict=False):
            assert got.points.tobytes() == want.points.tobytes() and got.timestamp == want.timestamp, item
    if code == 0:  # a flip that is not reported must change nothing the detector sees
        assert len(readable) == len(source_frames), item
        for got, want in zip(readable, source_frames, strict=True):
            assert got.points.tobytes() == want.points.tobytes(), item
            assert got.timestamp == want.timestamp and np.array_equal(got.pose, want.pose), item
    return code


def check_recording_corpus(model: Path, tmp_path: Path, capsys, cuts: int, flips: int) -> dict[str, int]:
    source = tmp_path / "drive.mcap"
    corpus.write_drive(source)
    code, summary, written, _ = detect(source, model, tmp_path, capsys)
    assert code == 0 and len(written) == 8 and summary["complete"]
    source_frames = list(open_recording(source).frames())
    tally: dict[str, int] = {}
    for item in corpus.damage(source, tmp_path / "damaged", cuts, flips, seed=0):
        code = check_damaged_recording(item, source_frames, model, tmp_path, capsys)
        key = f"{item.kind} exit {code}"
        tally[key] = tally.get(key, 0) + 1
    return tally


def test_cut_and_byte_flipped_mcaps_exit_0_1_or_3_with_a_record_per_decodable_frame(small_onnx, tmp_path,
                                                                                    capsys):
    """9 cuts and 4 byte flips of an 8-frame ROS2 MCAP: no exception, exit 3 for every cut (1 with a
    one-line error where nothing can be opened), one JSON record per frame the reader yields, and a flip
    is either reported or leaves points, stamps and poses bit for bit as they were."""
    tally = check_recording_corpus(small_onnx, tmp_path, capsys, cuts=4, flips=4)
    assert tally.get("cut exit 3", 0) >= 5


@pytest.mark.slow
def test_many_cut_and_byte_flipped_mcaps_keep_the_exit_code_and_record_contract(small_onnx, tmp_path, capsys):
    """As above over 40 cuts (and the edges) and 60 flips."""
    print(check_recording_corpus(small_onnx, tmp_path, capsys, cuts=40, flips=60))


def test_messages_out_of_time_order_and_duplicates_are_processed_and_each_reset_is_reported(
        history_onnx, tmp_path, capsys):
    """Clouds stamped 0, .1, .2, .15, .3, .3, .4 s: every one gets a record, the step back and the repeat
    each reset the history with their reason in the record and the summary; poses follow the stamps."""
    offsets = (0.0, 0.1, 0.2, 0.15, 0.3, 0.3, 0.4)
    path = tmp_path / "shuffled.mcap"
    corpus.write_drive(path, offsets)
    code, summary, written, _ = detect(path, history_onnx, tmp_path, capsys)
    assert code == 0 and summary["complete"]
    reasons = [r["diagnostics"]["reset_reason"] for r in written]
    assert reasons == ["first frame", None, None, "timestamp went backwards by 0.05 s", None,
                       "timestamp repeated", None]
    assert any("history reset: timestamp went backwards" in w for w in written[3]["diagnostics"]["warnings"])
    assert summary["resets"]["count"] == 3
    assert [r["diagnostics"]["history_size"] for r in written][3] == 0
    for frame, offset in zip(open_recording(path).frames(), offsets, strict=True):
        assert np.allclose(frame.pose, corpus.drive_pose(offset), atol=1e-6)


def test_recording_without_a_pose_topic_still_gives_every_frame_and_reports_no_pose(small_onnx, tmp_path,
                                                                                    capsys):
    """Clouds only: all 8 frames are detected, each after the first resets with "no pose", and the
    summary and the reader's warnings count the frames without pose."""
    path = tmp_path / "no_pose.mcap"
    corpus.write_drive(path, poses=False)
    code, summary, written, _ = detect(path, small_onnx, tmp_path, capsys)
    assert code == 0 and len(written) == 8 and summary["frames_processed"] == 8
    assert all(r["pose"] is False and "error" not in r for r in written)
    assert [r["diagnostics"]["reset_reason"] for r in written][1:] == ["no pose: unaligned"] * 7
    assert summary["frames_without_pose"] == 8
    assert any("8 of 8 frames have no pose" in w for w in summary["reader"]["warnings"])


def test_chunk_with_a_flipped_byte_is_skipped_and_counted_not_read_as_data(small_onnx, tmp_path, capsys):
    """A byte inverted in an uncompressed cloud chunk fails its CRC: the cloud is skipped, counted, exit 3."""
    source = tmp_path / "drive.mcap"
    corpus.write_drive(source, compression=CompressionType.NONE)
    data = source.read_bytes()
    cloud = corpus.encode_pointcloud2(corpus.drive_cloud(4), "base_link", corpus.T0 + 0.4)["data"]
    offset = data.find(bytes(cloud[:64]))
    assert offset > 0
    damaged = tmp_path / "flipped.mcap"
    damaged.write_bytes(corpus.flip(data, offset + 100))
    code, summary, written, _ = detect(damaged, small_onnx, tmp_path, capsys)
    assert code == 3 and len(written) == 7
    stamps = [round(r["timestamp"] - corpus.T0, 3) for r in written]
    assert stamps == [0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 0.7]  # the flipped cloud is gone, not garbled
    assert any("CRCValidationError" in reason for reason in summary["reader"]["skipped"])


# --- long run ------------------------------------------------------------------------------------------


# The soak runs in a fresh interpreter: a test worker's resident size carries whatever the tests before it
# allocated and freed (torch among them), which moved it by 15 MiB over a run whose own loop grows by 0.4.
SOAK = r"""
import json, os, sys, time
from pathlib import Path
import numpy as np
from lef_runtime.detector import Detector
from lef_runtime.geometry import yaw_pose

def rss():  # resident set size of this process (Linux /proc/self/statm)
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")

data = np.load(sys.argv[2])
sweeps = [data[f"s{i}"] for i in range(len(data.files))]
detector = Detector(sys.argv[1], score_threshold=0.0)
k = detector.grid.history_size
peaks, resets, over_k, finite = [], 0, 0, True
for i in range(2000):  # drive(): sweep i mod len, 10 m/s forward with a slow turn, 10 Hz
    if i == 100:
        first, start = rss(), time.perf_counter()
    detections = detector.step(sweeps[i % len(sweeps)], yaw_pose(1.0 * i, 0.0, 0.01 * i), 0.1 * i)
    features = detector.state.history["history_features"]
    over_k += detections.diagnostics.history_size > k
    finite = finite and bool(np.isfinite(features).all())
    peaks.append(float(np.abs(features).max()))
    resets += detections.diagnostics.reset
print(json.dumps({"first": first, "last": rss(), "over_k": over_k, "finite": finite, "peaks": peaks,
                  "resets": resets, "fps": 1900 / (time.perf_counter() - start)}))
"""


@pytest.mark.slow
def test_two_thousand_frames_keep_memory_flat_and_the_state_bounded(history_onnx, sweeps, tmp_path):
    """2,000 frames through one Detector in a fresh process: RSS grows < 10 MB after 100 warm-up frames,
    history_size <= K every frame, features finite with a max that does not drift, and no reset after the
    first frame."""
    data = tmp_path / "sweeps.npz"
    np.savez(data, **{f"s{i}": points for i, points in enumerate(sweeps)})
    done = subprocess.run([sys.executable, "-c", SOAK, str(history_onnx), str(data)], capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    soak = json.loads(done.stdout.strip().splitlines()[-1])
    peaks, growth = soak["peaks"], soak["last"] - soak["first"]
    print(f"\nsoak: first RSS {soak['first'] / 2**20:.1f} MiB, last RSS {soak['last'] / 2**20:.1f} MiB, "
          f"growth {growth / 2**20:.2f} MiB, {soak['fps']:.1f} frames/s, feature max {max(peaks):.3g} "
          f"(first half {max(peaks[:1000]):.3g}, second {max(peaks[1000:]):.3g})")
    assert soak["over_k"] == 0 and soak["finite"]
    assert growth < 10 * 2**20
    assert soak["resets"] == 1
    assert max(peaks[1000:]) <= 2 * max(peaks[:1000])


def test_a_three_million_point_frame_is_trimmed_deterministically_and_every_point_is_counted(small_onnx):
    """3M points (far beyond P x S): the step runs, keeps at most the capacities, counts every dropped
    point by reason, and a second run gives bitwise the same detections."""
    rng = np.random.default_rng(7)
    points = np.concatenate([rng.uniform(-20, 20, (3_000_000, 2)), rng.uniform(-1, 3, (3_000_000, 1)),
                             rng.uniform(0, 1, (3_000_000, 1))], axis=1).astype(np.float32)
    runs = []
    for _ in range(2):
        det = Detector(small_onnx).step(points, np.eye(4), 0.0)
        d = det.diagnostics
        grid = Detector(small_onnx).grid
        kept = d.points_in - sum(d.points_dropped.values())
        assert d.points_in == 3_000_000 and 0 < kept <= grid.max_pillars * grid.max_points_per_pillar
        assert d.pillars == grid.max_pillars and d.pillars_dropped > 0
        assert d.points_dropped["out_of_range"] > 0 and d.points_dropped["pillar_overflow"] > 0
        runs.append((det.boxes.tobytes(), det.scores.tobytes()))
    assert runs[0] == runs[1]
