"""Per-frame backends: the `Backend` protocol and the onnxruntime one.

A backend runs one frame of the stateless graph: `step(inputs) -> outputs`, keyed by the contract's
tensor names (`lef_runtime.contract`), and says what it is through `metadata`. `OnnxBackend` checks
the model file against its own metadata when it opens it, and every input of every step against the
grid, before onnxruntime sees it; each refusal names the tensor, the dimension, what was expected and
what came.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np
import onnxruntime as ort
from onnxruntime.capi import onnxruntime_pybind11_state as ort_state

from .contract import CHECKSUM_KEY, CONTRACT_VERSION, Grid, ModelMetadata, file_checksum
from .errors import ContractVersionError, GraphSpecError, InputError, ModelError, ModelLoadError

Spec = tuple[tuple[int, ...], np.dtype]  # (shape, dtype) as `Grid.input_specs()` gives them

# onnxruntime's element type names -> numpy dtype names
_ORT_DTYPES = {"tensor(float)": "float32", "tensor(double)": "float64", "tensor(float16)": "float16",
               "tensor(int32)": "int32", "tensor(int64)": "int64", "tensor(int8)": "int8",
               "tensor(uint8)": "uint8", "tensor(bool)": "bool"}
_ORT_ERRORS = (ort_state.Fail, ort_state.InvalidArgument, ort_state.InvalidGraph, ort_state.InvalidProtobuf,
               ort_state.NoSuchFile, ort_state.NotImplemented, ort_state.RuntimeException)


class Backend(Protocol):
    """Anything that runs one frame of the contract graph."""

    metadata: ModelMetadata

    def step(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


def tensor_mismatch(shape: Sequence[int | str | None], dtype: str, spec: Spec) -> tuple[str, str, str] | None:
    """(aspect, expected, got) of the first way a tensor's shape or dtype name differs from `spec`.

    aspect is "rank", "dimension i" or "dtype"; a symbolic (str) or unknown (None) dimension never
    matches a fixed one. None when the tensor fits.
    """
    want_shape, want_dtype = spec
    if len(shape) != len(want_shape):
        return "rank", f"{len(want_shape)}, shape {tuple(want_shape)}", f"{len(shape)}, shape {tuple(shape)}"
    for i, (got, want) in enumerate(zip(shape, want_shape, strict=True)):
        if got != want:
            return f"dimension {i}", str(want), repr(got) if not isinstance(got, int) else str(got)
    if dtype != np.dtype(want_dtype).name:
        return "dtype", np.dtype(want_dtype).name, dtype
    return None


def check_inputs(inputs: Mapping[str, np.ndarray], specs: Mapping[str, Spec]) -> None:
    """Raise InputError unless `inputs` holds exactly the arrays `specs` names, in their shapes and dtypes."""
    for name in inputs:
        if name not in specs:
            raise InputError(name, f"one of the graph inputs {tuple(specs)}",
                             "an input the graph does not have")
    for name, spec in specs.items():
        if name not in inputs:
            raise InputError(name, f"an array of shape {spec[0]} {np.dtype(spec[1]).name}", "nothing")
        array = inputs[name]
        if not isinstance(array, np.ndarray):
            raise InputError(name, "a numpy array", type(array).__name__)
        mismatch = tensor_mismatch(array.shape, array.dtype.name, spec)
        if mismatch:
            aspect, expected, got = mismatch
            raise InputError(f"{name} {aspect}", expected, got)


def read_metadata(props: Mapping[str, str], path: str) -> ModelMetadata:
    """Parse a model's metadata_props; refuse another contract version, a missing key or a bad value."""
    version = props.get("lef.contract_version")
    if version is None:
        raise ModelLoadError(path, "metadata key 'lef.contract_version' is missing (not a LEF model?)")
    if version != CONTRACT_VERSION:
        raise ContractVersionError(version, CONTRACT_VERSION, path)
    try:
        return ModelMetadata.from_props(dict(props))
    except KeyError as error:
        raise ModelLoadError(path, f"metadata key {error.args[0]!r} is missing") from error
    except (ValueError, TypeError) as error:
        raise ModelLoadError(path, f"metadata has an invalid value: {error}") from error


def check_graph(session: ort.InferenceSession, grid: Grid, path: str) -> None:
    """Raise GraphSpecError unless the session's inputs and outputs are exactly the grid's specs."""
    for kind, nodes, specs in (("input", session.get_inputs(), grid.input_specs()),
                               ("output", session.get_outputs(), grid.output_specs())):
        declared = {node.name: node for node in nodes}
        for name in specs:
            if name not in declared:
                raise GraphSpecError(path, name, f"graph {kind}", "present", "missing")
        for name, node in declared.items():
            if name not in specs:
                raise GraphSpecError(path, name, f"graph {kind}", "absent (not in the contract)", "present")
            mismatch = tensor_mismatch(node.shape, _ORT_DTYPES.get(node.type, node.type), specs[name])
            if mismatch:
                aspect, expected, got = mismatch
                raise GraphSpecError(path, name, f"{kind} {aspect}", expected, got)


def session_options(threads: int = 2, spin: bool = False) -> ort.SessionOptions:
    """onnxruntime options as OnnxBackend sets them: `threads` intra-op threads, 1 inter-op, full graph
    optimisation, errors-only logging. spin: idle intra-op threads spin-wait for the next parallel
    section (onnxruntime's session.intra_op.allow_spinning) instead of sleeping.

    Off by default. On the 2-core development machine (the loaded-host study in docs/performance.md,
    the Detector loop): with the CPU otherwise idle, spinning made a step 1.04-1.12x faster; with one
    or two other busy processes on the CPU it made it 1.4-1.7x slower. Spinning threads also take CPU
    time from whatever runs next, PyTorch included when the two are timed in turn.
    """
    if not isinstance(threads, int) or threads < 1:
        raise InputError("threads", "a positive int", repr(threads))
    options = ort.SessionOptions()
    options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "1" if spin else "0")
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3  # errors only: the constant-folding notes on load are noise
    return options


class OnnxBackend:
    """One onnxruntime InferenceSession of a contract model file.

    threads: intra-op threads (default 2; inter-op is 1); spin: idle threads spin-wait instead of
    sleeping (default off, see `session_options`); providers: onnxruntime execution providers
    (default CPU). Opening refuses a missing or unreadable file, another contract version, incomplete
    metadata, and a graph whose inputs or outputs differ from `metadata.grid`'s specs.
    """

    def __init__(self, path: str | Path, *, providers: Sequence[str] | None = None,
                 threads: int | None = None, spin: bool = False) -> None:
        self.path = Path(path)
        name = str(self.path)
        if not self.path.is_file():
            raise ModelLoadError(name, "no such file")
        options = session_options(2 if threads is None else threads, spin)
        data = self.path.read_bytes()
        try:  # onnxruntime prints a provider-fallback notice to stdout on failure: keep stdout clean (--json)
            with contextlib.redirect_stdout(io.StringIO()):
                self.session = ort.InferenceSession(data, sess_options=options,
                                                    providers=list(providers or ["CPUExecutionProvider"]))
        except (*_ORT_ERRORS, UnicodeDecodeError) as error:  # a damaged string field fails to decode
            reason = f"onnxruntime cannot read it ({type(error).__name__}: {error})"
            raise ModelLoadError(name, reason) from error
        props = self.session.get_modelmeta().custom_metadata_map
        recorded = props.get(CHECKSUM_KEY)
        if recorded is not None and file_checksum(data, recorded) != recorded:
            raise ModelLoadError(name, f"its bytes do not match the SHA-256 in its metadata "
                                       f"({CHECKSUM_KEY}): the file is corrupted; export or fetch it again")
        self.metadata = read_metadata(props, name)
        check_graph(self.session, self.metadata.grid, name)
        self._input_specs = self.metadata.grid.input_specs()
        self._output_names = [node.name for node in self.session.get_outputs()]

    def step(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Run one frame. inputs/outputs keyed by contract name; each input is checked first (InputError)."""
        check_inputs(inputs, self._input_specs)
        try:
            values = self.session.run(self._output_names, inputs)
        except _ORT_ERRORS as error:
            raise ModelError(f"model {self.path}: the graph failed on this frame: {error}") from error
        return dict(zip(self._output_names, values, strict=True))


class RecordingBackend:
    """Any backend, keeping what each step received and returned: for tests, golden fixtures and the
    benchmark's arithmetic count.

    inputs: copies of each step's inputs (the arrays themselves with copy=False, which adds no time to
    a timed step); outputs: the arrays the backend returned, as the caller got them. keep: how many of
    the latest steps to keep (None: all)."""

    def __init__(self, backend: Backend, *, keep: int | None = None, copy: bool = True) -> None:
        self.backend, self.metadata, self.keep, self.copy = backend, backend.metadata, keep, copy
        self.inputs: list[dict[str, np.ndarray]] = []
        self.outputs: list[dict[str, np.ndarray]] = []

    def step(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        kept = {name: np.array(value) for name, value in inputs.items()} if self.copy else dict(inputs)
        outputs = self.backend.step(inputs)
        self.inputs.append(kept)
        self.outputs.append(outputs)
        if self.keep is not None:
            del self.inputs[:-self.keep], self.outputs[:-self.keep]
        return outputs
