"""The checksum a model file carries of itself (`contract.file_checksum`), written after every edit of the
file; onnx alone, no torch."""

from __future__ import annotations

from pathlib import Path

import onnx
from lef_runtime import contract as c
from lef_runtime.errors import ModelError


class ExportError(ModelError):
    """The exported graph does not reproduce the PyTorch reference, or cannot be sealed."""


def seal(path: str | Path) -> str:
    """Record the file's own SHA-256 in its metadata (`contract.file_checksum`); the runtime checks it."""
    path = Path(path)
    proto = onnx.load(str(path))
    props = {p.key: p for p in proto.metadata_props}
    if c.CHECKSUM_KEY in props:
        props[c.CHECKSUM_KEY].value = c.CHECKSUM_PLACEHOLDER
    else:
        proto.metadata_props.add(key=c.CHECKSUM_KEY, value=c.CHECKSUM_PLACEHOLDER)
    data = proto.SerializeToString()
    if data.count(c.CHECKSUM_PLACEHOLDER.encode()) != 1:
        raise ExportError(f"{path}: the checksum placeholder is not unique in the serialized file")
    digest = c.file_checksum(data)
    path.write_bytes(data.replace(c.CHECKSUM_PLACEHOLDER.encode(), digest.encode(), 1))
    return digest
