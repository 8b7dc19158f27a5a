"""Reading a policy archive (``policy.npz``) that may be hostile: structure first, then arrays.

An ``.npz`` is a zip of ``.npy`` arrays. :func:`read_arrays` refuses, naming the entry, before
anything is decompressed beyond the ``.npy`` headers:

* bytes that are not a zip, or a zip whose directory cannot be read;
* more entries than allowed, entry names that are not plain ``NAME.npy``, duplicated names,
  encrypted entries, compression other than stored or deflate;
* declared sizes adding up to more than the decompressed-size limit;
* ``.npy`` headers that are not parsable, dtypes other than real floats, shapes whose size
  does not match the entry's declared size, and shapes the caller's ``expect`` refuses (for a
  policy: layers that do not chain from the observation to the actions,
  :func:`flight_bundle.inference.check_shapes`).

Only then are the arrays decompressed, entry by entry, never past the declared sizes (the zip
reader stops there, and a CRC or length mismatch, a truncated stream or a lying header is
refused). The ground (``pipeline update make``) and the satellite run this same code.
"""

from __future__ import annotations

import io
import re
import zipfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from schemas.errors import BundleError

#: An entry's name: a plain array name and ``.npy``.
ENTRY_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}\.npy$")
#: Longest ``.npy`` header read [byte].
MAX_HEADER_BYTES = 4096
#: Array dtypes accepted: real floats of these sizes [byte].
FLOAT_SIZES = (2, 4, 8)
#: What parsing hostile bytes may raise: the zip reader, zlib and numpy's header parser raise
#: many types (BadZipFile, EOFError, ValueError, SyntaxError, tokenize.TokenError, ...), and
#: every one of them means "refused", so all are caught where such bytes are parsed.
_ZIP_ERRORS = (Exception,)


@dataclass(frozen=True)
class ArrayHeader:
    """What an entry's ``.npy`` header declares.

    Attributes:
        name: The array's name (the entry without ``.npy``).
        shape: Its shape.
        dtype: Its dtype.
    """

    name: str
    shape: tuple[int, ...]
    dtype: np.dtype


def read_arrays(
    data: bytes,
    where: str,
    *,
    max_entries: int,
    max_bytes: int,
    expect: Callable[[Mapping[str, tuple[int, ...]]], None] | None = None,
) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz``, after its structure and sizes are checked (module docstring).

    Args:
        data: The archive's bytes.
        where: The file's name for messages (``"policy.npz"``).
        max_entries: Most entries accepted.
        max_bytes: [byte] Largest decompressed size of all entries together.
        expect: Called with ``{name: shape}`` from the headers, before any array is read;
            raises to refuse.

    Raises:
        BundleError: the first problem, naming the entry.
    """
    if not data.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        raise BundleError(f"{where}: not a zip archive (an .npz is a zip of .npy arrays): "
                          f"{len(data)} bytes starting {data[:8]!r}; refused")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except _ZIP_ERRORS as exc:
        raise BundleError(f"{where}: damaged zip archive ({type(exc).__name__}: "
                          f"{str(exc)[:200]}); refused") from exc
    with archive:
        headers = _check_entries(archive, infos, where, max_entries, max_bytes)
        if expect is not None:
            try:
                expect({h.name: h.shape for h in headers.values()})
            except BundleError as exc:
                raise BundleError(f"{where}: {exc}") from exc
        arrays = {}
        for info in infos:
            name = headers[info.filename].name
            try:
                with archive.open(info) as fh:
                    arr = np.lib.format.read_array(fh, allow_pickle=False,
                                                   max_header_size=MAX_HEADER_BYTES)
                    if fh.read(1):
                        raise ValueError("data past the array's end")
            except _ZIP_ERRORS as exc:
                raise BundleError(f"{where}: entry {info.filename!r}: unreadable "
                                  f"({type(exc).__name__}: {str(exc)[:200]}); refused") from exc
            arrays[name] = arr
    return arrays


def _check_entries(archive: zipfile.ZipFile, infos: list[zipfile.ZipInfo], where: str,
                   max_entries: int, max_bytes: int) -> dict[str, ArrayHeader]:
    """Every entry's name, flags, declared size and ``.npy`` header, before any data."""
    if not infos:
        raise BundleError(f"{where}: an empty zip archive holds no arrays; refused")
    if len(infos) > max_entries:
        raise BundleError(f"{where}: {len(infos)} entries, more than the {max_entries} "
                          "allowed; refused")
    total = 0
    seen: set[str] = set()
    for info in infos:
        entry = info.filename
        if not ENTRY_NAME.match(entry):
            raise BundleError(f"{where}: entry {entry[:80]!r}: expected a plain 'NAME.npy' "
                              "(no folders, no '..'); refused")
        if entry in seen:
            raise BundleError(f"{where}: entry {entry!r}: appears twice; refused")
        seen.add(entry)
        if info.flag_bits & 0x1:
            raise BundleError(f"{where}: entry {entry!r}: encrypted; refused")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise BundleError(f"{where}: entry {entry!r}: compression method "
                              f"{info.compress_type}, expected stored (0) or deflate (8); "
                              "refused")
        total += info.file_size
        if total > max_bytes:
            raise BundleError(
                f"{where}: entry {entry!r}: decompresses past {max_bytes} bytes (declared "
                f"{total} so far, {info.file_size} for this entry from {info.compress_size} "
                "compressed); refused"
            )
    headers = {}
    for info in infos:
        headers[info.filename] = _header(archive, info, where)
    return headers


def _header(archive: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> ArrayHeader:
    entry = info.filename
    try:
        with archive.open(info) as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, _fortran, dtype = np.lib.format.read_array_header_1_0(
                    fh, max_header_size=MAX_HEADER_BYTES)
            elif version == (2, 0):
                shape, _fortran, dtype = np.lib.format.read_array_header_2_0(
                    fh, max_header_size=MAX_HEADER_BYTES)
            else:
                raise ValueError(f"npy format version {version}, expected 1.0 or 2.0")
            offset = fh.tell()
    except _ZIP_ERRORS as exc:
        raise BundleError(f"{where}: entry {entry!r}: not a readable .npy array "
                          f"({type(exc).__name__}: {str(exc)[:200]}); refused") from exc
    if dtype.kind != "f" or dtype.itemsize not in FLOAT_SIZES or dtype.hasobject:
        raise BundleError(f"{where}: entry {entry!r}: dtype {dtype.str!r}, expected real floats "
                          f"of {'/'.join(str(8 * s) for s in FLOAT_SIZES)} bits; refused")
    if len(shape) > 2:
        raise BundleError(f"{where}: entry {entry!r}: {len(shape)} dimensions {shape}, a policy "
                          "array has at most 2; refused")
    need = int(np.prod(shape, dtype=object)) * dtype.itemsize + offset
    if need != info.file_size:
        raise BundleError(f"{where}: entry {entry!r}: header says {shape} {dtype.str} "
                          f"({need} bytes with its header), the zip says {info.file_size}; "
                          "refused")
    return ArrayHeader(name=entry.removesuffix(".npy"), shape=tuple(shape), dtype=dtype)
