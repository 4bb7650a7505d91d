"""The model file container: one self-describing file, arrays ready to memory-map.

Layout (all integers little-endian)::

    0   16 bytes  magic  b"GAITCAST-MODEL\\0\\0"
    16  u32       format version (FORMAT_VERSION)
    20  u32       reserved, 0
    24  u64       header length H
    32  H bytes   header: UTF-8 JSON {"meta": {...}, "arrays": {name: {dtype, shape,
                  offset, nbytes}}, "sha256": hex}
    ...           each array, C order, at a 64-byte aligned offset

``sha256`` covers the header without the ``sha256`` key (canonical JSON: sorted
keys, no spaces) and then every array's bytes and padding in file order, so a
flipped byte anywhere is caught (in the header's own padding, as malformed JSON). Loading checks everything and raises :class:`ModelError` with a
message that names the file and the problem; it never lets a numpy or JSON
traceback through. What the arrays and meta mean is the trainer's business; this
module only stores and validates.
"""

from __future__ import annotations

import hashlib
import json
import math
import mmap
import os
import struct
from dataclasses import dataclass

import numpy as np

from gaitcast.errors import ModelError

MAGIC = b"GAITCAST-MODEL\0\0"
FORMAT_VERSION = 1
ALIGN = 64
_PREFIX = struct.Struct("<16sIIQ")
ALLOWED_DTYPES = {"<f2", "<f4", "<f8", "<i4", "<i8", "|u1", "|b1"}


@dataclass
class ModelFile:
    """A loaded model file.

    Attributes
    ----------
    path : str
    meta : dict
    arrays : dict of str to ndarray
        Read-only: views of the mapped file (``use_mmap=True``) or copies, one per array.
    sha256 : str
        The content hash (hex).
    """

    path: str
    meta: dict
    arrays: dict[str, np.ndarray]
    sha256: str


def _canonical(obj: dict) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _pad(n: int) -> int:
    return (-n) % ALIGN


def save_model(path: str | os.PathLike, arrays: dict[str, np.ndarray], meta: dict) -> str:
    """Write a model file atomically (a temporary file renamed into place).

    Parameters
    ----------
    path : str
    arrays : dict of str to ndarray
        Stored little-endian, C order; dtypes float32/64, int32/64, uint8, bool.
    meta : dict
        JSON-serialisable description (format details, provenance, licence).

    Returns
    -------
    str
        The content hash (hex sha256).
    """
    path = os.fspath(path)
    prepared = {}
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        a = a.astype(a.dtype.newbyteorder("<")) if a.dtype.byteorder == ">" else a
        if a.dtype.str not in ALLOWED_DTYPES:
            raise ValueError(f"array {name!r}: dtype {a.dtype} cannot be stored")
        prepared[name] = a
    # Offsets depend on the header's length, which depends on the offsets: lay the
    # arrays out after a header padded to a fixed, generous size.
    table = {n: {"dtype": a.dtype.str, "shape": list(a.shape), "offset": 0, "nbytes": int(a.nbytes)} for n, a in prepared.items()}
    head_len = len(_canonical({"meta": meta, "arrays": table, "sha256": "0" * 64})) + 32 * len(table) + 64
    head_len += _pad(_PREFIX.size + head_len)
    offset = _PREFIX.size + head_len
    for n, a in prepared.items():
        table[n]["offset"] = offset
        offset += a.nbytes + _pad(a.nbytes)
    digest = hashlib.sha256(_canonical({"meta": meta, "arrays": table}))
    for a in prepared.values():
        digest.update(memoryview(a).cast("B"))
        digest.update(b"\0" * _pad(a.nbytes))
    header = _canonical({"meta": meta, "arrays": table, "sha256": digest.hexdigest()})
    if len(header) > head_len:
        raise AssertionError("header outgrew its reserved space")  # pragma: no cover
    header += b" " * (head_len - len(header))
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(_PREFIX.pack(MAGIC, FORMAT_VERSION, 0, head_len))
        f.write(header)
        for a in prepared.values():
            f.write(memoryview(a).cast("B"))
            f.write(b"\0" * _pad(a.nbytes))
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return digest.hexdigest()


def load_model(path: str | os.PathLike, *, required: dict[str, tuple[str, int]] | None = None, use_mmap: bool = True) -> ModelFile:
    """Read and validate a model file.

    Parameters
    ----------
    path : str
    required : dict of str to (dtype str, ndim), optional
        Arrays that must be present, with their dtype (e.g. ``"<f4"``) and rank.
    use_mmap : bool
        Map the file instead of reading it into memory.

    Raises
    ------
    ModelError
        Missing or unreadable file, wrong magic or version, truncated, malformed
        header, bad array table, missing or mistyped arrays, content hash mismatch.
    """
    path = os.fspath(path)

    def fail(problem: str) -> ModelError:
        return ModelError(f"{path}: {problem}")

    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < _PREFIX.size:
                raise fail(f"truncated: {size} bytes, the prefix alone needs {_PREFIX.size}")
            data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if use_mmap else f.read()
    except ModelError:
        raise
    except OSError as e:
        raise fail(f"cannot read model file: {e.strerror or e}") from None
    magic, version, reserved, head_len = _PREFIX.unpack_from(data, 0)
    if magic != MAGIC:
        raise fail("not a gaitcast model file (wrong magic bytes)")
    if reserved != 0:
        raise fail("corrupt prefix (reserved field not zero)")
    if version != FORMAT_VERSION:
        raise fail(f"model format version {version}; this gaitcast reads version {FORMAT_VERSION} (rebuild it with gaitcast train)")
    if _PREFIX.size + head_len > size:
        raise fail(f"truncated: the header needs {head_len} bytes, the file has {size - _PREFIX.size}")
    def no_constants(name: str):
        raise ValueError(f"{name} is not allowed in a model header")

    try:
        header = json.loads(bytes(data[_PREFIX.size : _PREFIX.size + head_len]).decode(), parse_constant=no_constants)
        meta, table, expected = header["meta"], header["arrays"], header["sha256"]
        if not isinstance(meta, dict) or not isinstance(table, dict) or not isinstance(expected, str):
            raise TypeError("wrong types")
        digest = hashlib.sha256(_canonical({"meta": meta, "arrays": table}))
    except (UnicodeDecodeError, ValueError, KeyError, TypeError, RecursionError, OverflowError) as e:
        raise fail(f"malformed header ({e.__class__.__name__}: {e})") from None

    arrays: dict[str, np.ndarray] = {}
    for name, spec in sorted(table.items(), key=lambda kv: kv[1].get("offset", 0) if isinstance(kv[1], dict) else 0):
        try:
            dtype, shape, offset, nbytes = np.dtype(spec["dtype"]), tuple(int(s) for s in spec["shape"]), int(spec["offset"]), int(spec["nbytes"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise fail(f"array {name!r}: malformed entry ({e})") from None
        if dtype.str not in ALLOWED_DTYPES or any(s < 0 for s in shape) or nbytes != math.prod(shape) * dtype.itemsize:
            raise fail(f"array {name!r}: inconsistent dtype/shape/size ({dtype}, {shape}, {nbytes} bytes)")
        if offset < _PREFIX.size + head_len or offset + nbytes > size:
            raise fail(f"truncated: array {name!r} needs bytes {offset}..{offset + nbytes}, the file has {size}")
        end = offset + nbytes + _pad(nbytes)
        digest.update(memoryview(data)[offset:end])  # the padding too: no byte goes unchecked
        array = np.frombuffer(memoryview(data)[offset : offset + nbytes], dtype=dtype).reshape(shape)
        if not use_mmap:  # each array its own copy: those a process does not need can be let go
            array = array.copy()
            array.flags.writeable = False
        arrays[name] = array
    if digest.hexdigest() != expected:
        raise fail(f"content hash mismatch: the file is corrupt (recorded {expected[:12]}..., computed {digest.hexdigest()[:12]}...)")
    for name, (dtype, ndim) in (required or {}).items():
        if name not in arrays:
            raise fail(f"missing array {name!r}")
        a = arrays[name]
        if a.dtype.str != dtype or a.ndim != ndim:
            raise fail(f"array {name!r} is {a.dtype.str} with {a.ndim} dimensions, expected {dtype} with {ndim}")
    return ModelFile(path, meta, arrays, expected)
