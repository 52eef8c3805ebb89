"""Versioned, pickle-free files: an ``.npz`` archive of arrays plus a JSON header.

Layout of every phasefilter file: the archive member ``__header__`` holds a UTF-8 JSON
object ``{"format": "phasefilter", "kind": <str>, "version": <int>, "checksums": {array
name: SHA-256 of its dtype, shape and bytes}, "header_checksum": <SHA-256 of the rest of
the header>, ...metadata}``; every other member is a plain numeric array. Loading verifies
the header's checksum and every array's, so a changed task name, basis width or prior is
refused like a changed array; a file without checksums (written by another program, or by
a phasefilter before they covered the header) is refused unless the caller passes
``verify=False``, which loads it with a warning. Before a member is read, its size in the
zip directory and its ``.npy`` header are checked against bounds, so a small file cannot
make the reader allocate gigabytes. Any damage a reader meets surfaces as one
``ValueError`` naming the file.

Files are written to a temporary name in the same folder and moved into place, so a crash
never leaves a half-written file under the final name.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

FORMAT_NAME = "phasefilter"
ZIP_MAGIC = b"PK\x03\x04"
#: Bounds on what a file may ask the reader to allocate or parse.
MAX_HEADER_BYTES = 16 * 2**20
MAX_HEADER_DEPTH = 32
NUMERIC_KINDS = "biuf"
#: The largest array member a file may hold, inflated (bytes).
MAX_MEMBER_BYTES = 2**31
#: A compressed member larger than this may inflate at most :data:`MAX_INFLATION` times.
INFLATION_FREE_BYTES = 16 * 2**20
MAX_INFLATION = 20
#: What a file that cannot be verified is told (the remedy included).
UNVERIFIED_HINT = (
    "pass verify=False (--no-verify at the command line) to load it unverified, and save it "
    "again to add them"
)


def _depth(value: Any, level: int = 0) -> int:
    """Nesting depth of a parsed JSON value (stops counting past the bound)."""
    if level > MAX_HEADER_DEPTH:
        return level
    if isinstance(value, dict):
        return max((_depth(v, level + 1) for v in value.values()), default=level + 1)
    if isinstance(value, list):
        return max((_depth(v, level + 1) for v in value), default=level + 1)
    return level


def _read_member(bundle: zipfile.ZipFile, info: zipfile.ZipInfo) -> NDArray[Any]:
    """One ``.npy`` member, its header checked against the bytes it holds before reading.

    A crafted header (a shape of 10^12 elements, an object dtype) is refused before any
    array is allocated.
    """
    if not info.filename.endswith(".npy"):
        raise ValueError(f"member {info.filename!r} is not an array")
    if info.file_size > MAX_MEMBER_BYTES:
        raise ValueError(
            f"member {info.filename!r} inflates to {info.file_size} bytes (at most "
            f"{MAX_MEMBER_BYTES} are read)"
        )
    if (
        info.compress_type != zipfile.ZIP_STORED
        and info.file_size > INFLATION_FREE_BYTES
        and info.file_size > MAX_INFLATION * max(info.compress_size, 1)
    ):
        raise ValueError(
            f"member {info.filename!r} inflates {info.file_size / max(info.compress_size, 1):.0f}"
            f"-fold to {info.file_size} bytes (phasefilter writes its arrays uncompressed)"
        )
    with bundle.open(info) as member:
        version = np.lib.format.read_magic(member)
        if version not in ((1, 0), (2, 0), (3, 0)):
            raise ValueError(f"member {info.filename!r} has an unknown .npy version")
        read_header = (
            np.lib.format.read_array_header_1_0
            if version == (1, 0)
            else np.lib.format.read_array_header_2_0
        )
        shape, fortran, dtype = read_header(member, max_header_size=2**16)
        if dtype.kind not in NUMERIC_KINDS or dtype.hasobject:
            raise ValueError(f"member {info.filename!r} is not numeric (dtype {dtype})")
        n_bytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
        if n_bytes > info.file_size:
            raise ValueError(
                f"member {info.filename!r} claims shape {shape} ({n_bytes} bytes) but holds "
                f"{info.file_size}"
            )
        data = member.read(n_bytes)
    if len(data) != n_bytes:
        raise ValueError(f"member {info.filename!r} is truncated")
    array = np.frombuffer(data, dtype=dtype)
    order = "F" if fortran else "C"
    return array.reshape(shape, order=order).copy()


def save_archive(
    path: str | os.PathLike[str],
    kind: str,
    version: int,
    arrays: dict[str, NDArray[Any]],
    metadata: dict[str, Any] | None = None,
) -> Path:
    """Write ``arrays`` and a JSON header atomically to ``path``.

    Parameters
    ----------
    path : path-like
        Destination; ``.npz`` is appended when missing.
    kind : str
        What the file holds, e.g. ``"InteractionProMP"``.
    version : int
        Format version of that kind.
    arrays : dict of str to array
        Numeric arrays; names must not start with ``__``.
    metadata : dict, optional
        JSON-serialisable extra header fields.

    Returns
    -------
    Path of the written file.
    """
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_name(path.name + ".npz")
    header = {"format": FORMAT_NAME, "kind": kind, "version": int(version)}
    header.update(metadata or {})
    payload = {name: np.asarray(value) for name, value in arrays.items()}
    for name, value in payload.items():
        if name.startswith("__"):
            raise ValueError(f"Expected array names without a leading '__', got {name!r}")
        if value.dtype == object:
            raise TypeError(f"Expected numeric array for {name!r}, got dtype object")
    header["checksums"] = {name: array_checksum(value) for name, value in payload.items()}
    header["header_checksum"] = header_checksum(header)
    payload["__header__"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    return atomic_write(path, lambda handle: np.savez(handle, **payload))


def array_checksum(array: NDArray[Any]) -> str:
    """SHA-256 of an array's dtype, shape and C-ordered bytes (hex)."""
    array = np.ascontiguousarray(array)
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(array.tobytes())
    return digest.hexdigest()


def header_checksum(header: dict[str, Any]) -> str:
    """SHA-256 of a header's canonical JSON, its own ``header_checksum`` field left out."""
    body = {key: value for key, value in header.items() if key != "header_checksum"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _umask() -> int:
    """The process's file-creation mask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], Any]) -> Path:
    """Call ``write(handle)`` on a temporary file beside ``path``, then move it into place.

    A crash or an exception inside ``write`` never leaves a partial file under ``path``
    (an existing file there stays untouched). Returns ``path`` as a :class:`Path`. The
    folder must exist: a mistyped one is an error, not created.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"Expected a file name to write, got the directory {path}")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"No such folder to write {path.name} into: {path.parent}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; files get the usual mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_archive(
    path: str | os.PathLike[str],
    kind: str,
    supported_versions: tuple[int, ...],
    *,
    verify: bool = True,
) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
    """Read a file written by :func:`save_archive`.

    Parameters
    ----------
    path : path-like
    kind : str
        The kind of file expected.
    supported_versions : tuple of int
    verify : bool
        Check the header's and every array's checksum and refuse a file without them
        (default). ``False`` skips the checks, with a :class:`UserWarning`: for a file you
        trust that was written without checksums.

    Returns
    -------
    arrays : dict of str to array
    header : dict

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the file is truncated or corrupt, is not a phasefilter file, holds another
        kind, or has an unsupported version.
    """
    path = Path(path)
    if not path.exists() and path.suffix != ".npz" and path.with_name(path.name + ".npz").exists():
        path = path.with_name(path.name + ".npz")  # save() appended the suffix
    if path.is_dir():
        raise ValueError(f"Expected a phasefilter file, got the directory {path}")
    if not path.exists():
        raise FileNotFoundError(f"No such phasefilter file: {path}")
    with open(path, "rb") as handle:
        magic = handle.read(4)
    if magic != ZIP_MAGIC:  # numpy would try it as a pickle and advise loading it unsafely
        raise ValueError(f"Cannot read {path}: not a phasefilter file (not an .npz archive)")
    try:
        with zipfile.ZipFile(path) as bundle:
            arrays = {
                info.filename.removesuffix(".npy"): _read_member(bundle, info)
                for info in bundle.infolist()
            }
    except MemoryError as exc:
        raise ValueError(f"Cannot read {path}: an array does not fit in memory") from exc
    except Exception as exc:  # a damaged file: whatever the parsers raise, one message
        raise ValueError(
            f"Cannot read {path}: truncated or not an .npz archive ({type(exc).__name__}: {exc})"
        ) from exc
    if "__header__" not in arrays:
        raise ValueError(f"Cannot read {path}: no phasefilter header (not a phasefilter file)")
    raw = arrays.pop("__header__")
    if raw.dtype != np.uint8 or raw.ndim != 1 or raw.size > MAX_HEADER_BYTES:
        raise ValueError(f"Cannot read {path}: corrupt header")
    try:
        header = json.loads(raw.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"Cannot read {path}: corrupt header") from exc
    if _depth(header) > MAX_HEADER_DEPTH:
        raise ValueError(f"Cannot read {path}: corrupt header (nested too deeply)")
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise ValueError(f"Cannot read {path}: not a phasefilter file")
    if header.get("kind") != kind:
        raise ValueError(
            f"Expected a file of kind {kind!r} at {path}, got kind {header.get('kind')!r}"
        )
    if header.get("version") not in supported_versions:
        raise ValueError(
            f"Unsupported {kind} file version {header.get('version')!r} in {path}; "
            f"this phasefilter reads versions {supported_versions}"
        )
    if not verify:
        warnings.warn(
            f"Loading {path} without verifying its checksums (verify=False)",
            UserWarning,
            stacklevel=3,
        )
        return arrays, header
    checksums, own = header.get("checksums"), header.get("header_checksum")
    if checksums is None or own is None:
        missing = "checksums" if checksums is None else "a header checksum"
        raise ValueError(f"Cannot verify {path}: the file has no {missing}; {UNVERIFIED_HINT}")
    if own != header_checksum(header):
        raise ValueError(f"Cannot read {path}: its header fails its checksum")
    if not isinstance(checksums, dict) or set(checksums) != set(arrays):
        raise ValueError(f"Cannot read {path}: its arrays do not match its checksum list")
    for name, value in arrays.items():
        if array_checksum(value) != checksums[name]:
            raise ValueError(f"Cannot read {path}: array {name!r} fails its checksum")
    return arrays, header


def require_arrays(
    arrays: dict[str, NDArray[Any]], names: tuple[str, ...], path: str | os.PathLike[str]
) -> None:
    """Raise ``ValueError`` if any of ``names`` is missing from a loaded archive."""
    missing = [name for name in names if name not in arrays]
    if missing:
        raise ValueError(f"Cannot read {path}: missing arrays {missing}")
