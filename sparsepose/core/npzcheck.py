"""A safe reader of numpy ``.npz`` archives from untrusted files, checked against a schema.

``numpy.load`` trusts what a file declares: a crafted member with an object dtype memory-maps raw
pointers (a segfault in ``sparsepose data info``), a declared shape of 10^12 elements allocates until
``MemoryError``, a truncated member raises whatever the zip or npy layer happens to raise. Here every
member is checked **before** anything is allocated or mapped:

1. the archive: a zip, no duplicate, encrypted or unknown members, every required member present,
   stored (not deflated) where the format memory-maps, each member's bytes inside the file;
2. each ``.npy`` header, read with ``numpy.lib.format.read_magic`` / ``read_array_header_*`` (never
   ``allow_pickle``): a plain numeric dtype from the member's allowed list (no object, void,
   structured or sub-array dtypes), C order, a shape of the schema's rank whose symbolic dimensions
   ("F", "S", ...) agree across members, and
   ``declared bytes = prod(shape) × itemsize = member size − header size`` exactly, within the
   member's maximum and (for arrays read into memory) the memory limit of :mod:`.resources`;
3. only then the data: memory-mapped read-only where allowed, otherwise read into one buffer of the
   declared size, and checked chunk-wise to be finite and within the member's range.

Every problem is a :class:`SparseposeError` naming the file and the member.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from sparsepose.core import resources
from sparsepose.core.errors import SparseposeError

#: npy header dictionaries numpy writes are ~120 characters; anything near this is crafted.
MAX_HEADER_CHARS = 4096
#: Members an archive of ours may have (a model of the largest sensible size has a few hundred).
MAX_MEMBERS = 4096
_CHUNK = 1 << 16
_LOCAL_HEADER = 30
_LOCAL_SIGNATURE = b"PK\x03\x04"
_NUMERIC_KINDS = "biuf"


@dataclass(frozen=True)
class Member:
    """What one ``.npy`` member may be.

    ``dtypes``: allowed ``dtype.str`` values (``"<f4"``, ``"|u1"``, ...). ``shape``: one entry per
    axis, an int (that exact size) or a name (a symbolic size that must agree wherever it appears);
    ``None`` allows any shape of at most ``max_ndim`` axes. ``finite``/``lo``/``hi``: value checks
    (floats only). ``max_bytes``: the largest declared data size.
    """

    dtypes: tuple[str, ...]
    shape: tuple[int | str, ...] | None = None
    max_ndim: int = 4
    finite: bool = True
    lo: float | None = None
    hi: float | None = None
    max_bytes: int = 1 << 40
    optional: bool = False


@dataclass(frozen=True)
class Schema:
    """An archive format: named ``.npy`` members, other (raw) members with a byte limit, and rules.

    ``members`` maps a member name (``"quat.npy"``) to its rule; ``default`` applies to ``.npy``
    members not named there (``None``: such members are refused). ``raw`` maps non-array member names
    to their maximum size. ``stored``: members must be stored, not deflated (the format mmaps them).
    """

    what: str
    members: Mapping[str, Member] = field(default_factory=dict)
    default: Member | None = None
    raw: Mapping[str, int] = field(default_factory=dict)
    stored: bool = False


@dataclass
class Archive:
    """The checked contents: arrays by member name, raw member bytes, the symbolic sizes found."""

    arrays: dict[str, np.ndarray]
    raw: dict[str, bytes]
    dims: dict[str, int]


@dataclass(frozen=True)
class _Header:
    shape: tuple[int, ...]
    dtype: np.dtype
    header_len: int


def read_archive(
    path: str | os.PathLike,
    schema: Schema,
    mmap: bool = False,
    arrays: bool = True,
    dims: Mapping[str, int] | None = None,
    memory_limit: int | None = None,
    only: Collection[str] | None = None,
) -> Archive:
    """Check ``path`` against ``schema`` and return its contents (see the module docstring).

    ``mmap``: memory-map stored members instead of reading them. ``arrays=False``: check and return
    only the raw members (cheap). ``only``: read just these ``.npy`` members (the others are still
    checked in the directory). ``dims``: symbolic sizes already known (e.g. from a header).
    """
    path = Path(path)
    if not path.is_file():
        raise SparseposeError(f"{path}: no such {schema.what} file")
    try:
        with zipfile.ZipFile(path) as zf:
            infos = _check_directory(path, zf, schema)
            raw = {n: _read_raw(path, zf, infos[n], limit) for n, limit in schema.raw.items() if n in infos}
            if not arrays:
                return Archive({}, raw, dict(dims or {}))
            if only is not None:
                infos = {n: i for n, i in infos.items() if n in only}
            return _read_arrays(path, zf, infos, schema, mmap, dict(dims or {}), raw, memory_limit)
    except zipfile.BadZipFile as exc:
        raise SparseposeError(f"{path}: not a readable {schema.what} file (not a zip archive: {exc})") from None
    except MemoryError:
        raise SparseposeError(f"{path}: not enough memory to read this {schema.what} file") from None
    except (OSError, EOFError, ValueError, NotImplementedError, RuntimeError, OverflowError, zlib.error) as exc:
        raise SparseposeError(f"{path}: corrupt {schema.what} file ({type(exc).__name__}: {_short(exc)})") from None


def _check_directory(path: Path, zf: zipfile.ZipFile, schema: Schema) -> dict[str, zipfile.ZipInfo]:
    infos = zf.infolist()
    if len(infos) > MAX_MEMBERS:
        raise SparseposeError(f"{path}: {len(infos)} members, more than a {schema.what} file has")
    names = [i.filename for i in infos]
    if len(set(names)) != len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise SparseposeError(f"{path}: member {twice[:200]!r} appears twice")
    missing = [n for n, rule in schema.members.items() if n not in names and not rule.optional]
    missing += [n for n in schema.raw if n not in names]
    if missing:
        raise SparseposeError(f"{path}: not a {schema.what} file (missing {', '.join(missing)})")
    size = path.stat().st_size
    out: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        name = info.filename
        if (
            name not in schema.members
            and name not in schema.raw
            and not (schema.default is not None and name.endswith(".npy"))
        ):
            raise SparseposeError(f"{path}: unexpected member {name!r} in a {schema.what} file")
        if info.flag_bits & 0x1:
            raise SparseposeError(f"{path}: member {name!r} is encrypted")
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise SparseposeError(f"{path}: member {name!r} uses an unsupported compression method")
        if schema.stored and info.compress_type != zipfile.ZIP_STORED:
            raise SparseposeError(
                f"{path}: member {name!r} is compressed; a {schema.what} file stores its members "
                "uncompressed (so they can be memory-mapped)"
            )
        if info.compress_type == zipfile.ZIP_STORED and info.compress_size != info.file_size:
            raise SparseposeError(f"{path}: member {name!r} declares inconsistent sizes")
        if info.header_offset + _LOCAL_HEADER + info.compress_size > size:
            raise SparseposeError(f"{path}: member {name!r} extends past the end of the file (truncated?)")
        out[name] = info
    return out


def _read_raw(path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int) -> bytes:
    if info.file_size > limit:
        raise SparseposeError(
            f"{path}: member {info.filename!r} declares {info.file_size} bytes, more than the {limit} allowed"
        )
    with zf.open(info) as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise SparseposeError(f"{path}: member {info.filename!r} is larger than the {limit} bytes allowed")
    return data


def _read_arrays(
    path: Path,
    zf: zipfile.ZipFile,
    infos: dict[str, zipfile.ZipInfo],
    schema: Schema,
    mmap: bool,
    dims: dict[str, int],
    raw: dict[str, bytes],
    memory_limit: int | None,
) -> Archive:
    limit = resources.memory_limit() if memory_limit is None else memory_limit
    headers: dict[str, tuple[Member, _Header]] = {}
    in_memory = 0
    named = [n for n in schema.members if n in infos]
    for name in named + sorted(n for n in infos if n not in schema.raw and n not in schema.members):
        rule = schema.members.get(name, schema.default)
        assert rule is not None
        with zf.open(infos[name]) as fh:
            head = _read_header(path, name, fh)
        _check_header(path, name, rule, head, infos[name], dims)
        headers[name] = (rule, head)
        if not (mmap and infos[name].compress_type == zipfile.ZIP_STORED):
            in_memory += infos[name].file_size
    if in_memory > limit:
        resources.check_memory(in_memory, f"{path}: reading {schema.what}", limit)
    out: dict[str, np.ndarray] = {}
    for name, (rule, head) in headers.items():
        info = infos[name]
        if mmap and info.compress_type == zipfile.ZIP_STORED:
            arr = _map(path, info, head)
        else:
            arr = _load(path, zf, info, head)
        _check_values(path, name, rule, arr)
        out[name] = arr
    return Archive(out, raw, dims)


def _read_header(path: Path, name: str, fh: IO[bytes]) -> _Header:
    """The npy header, parsed by numpy's own safe readers (``ast.literal_eval``, no pickles)."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fh, max_header_size=MAX_HEADER_CHARS)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(fh, max_header_size=MAX_HEADER_CHARS)
        else:
            raise ValueError(f"npy format version {version} is not supported")
    except Exception as exc:
        # numpy's header parser meets untrusted text here; ValueError, SyntaxError,
        # tokenize.TokenError, RecursionError, MemoryError ... all mean the same to the user.
        raise SparseposeError(f"{path}: member {name!r} is not a valid .npy array ({_short(exc)})") from None
    if fortran:
        raise SparseposeError(f"{path}: member {name!r} is stored in Fortran order; expected C order")
    return _Header(tuple(shape), dtype, fh.tell())


def _check_header(
    path: Path, name: str, rule: Member, head: _Header, info: zipfile.ZipInfo, dims: dict[str, int]
) -> None:
    dt = head.dtype
    if dt.hasobject or dt.fields is not None or dt.subdtype is not None or dt.kind not in _NUMERIC_KINDS:
        raise SparseposeError(f"{path}: member {name!r} has dtype {dt!s}; only plain numeric arrays are allowed")
    if dt.str not in rule.dtypes:
        raise SparseposeError(f"{path}: member {name!r} has dtype {dt.str}, expected {' or '.join(rule.dtypes)}")
    shape = head.shape
    if any(isinstance(d, bool) or not isinstance(d, int) or d < 0 for d in shape):
        raise SparseposeError(f"{path}: member {name!r} declares an invalid shape {shape}")
    declared = resources.array_bytes(shape, dt.itemsize)
    if declared > rule.max_bytes:
        raise SparseposeError(
            f"{path}: member {name!r} declares shape {shape} ({resources.format_bytes(declared)}), more than "
            f"the {resources.format_bytes(rule.max_bytes)} a {name} may have"
        )
    if declared != info.file_size - head.header_len:
        raise SparseposeError(
            f"{path}: member {name!r} declares shape {shape} ({declared} bytes) but holds "
            f"{info.file_size - head.header_len} bytes of data"
        )
    if rule.shape is None:
        if len(shape) > rule.max_ndim:
            raise SparseposeError(f"{path}: member {name!r} has {len(shape)} axes, at most {rule.max_ndim} allowed")
    else:
        _check_shape(path, name, rule.shape, shape, dims)


def _check_shape(
    path: Path, name: str, want: tuple[int | str, ...], shape: tuple[int, ...], dims: dict[str, int]
) -> None:
    text = "(" + ", ".join(str(d) for d in want) + ")"
    if len(shape) != len(want):
        raise SparseposeError(f"{path}: member {name!r} has shape {shape}, expected {text}")
    for axis, (w, d) in enumerate(zip(want, shape, strict=True)):
        if isinstance(w, int):
            if d != w:
                raise SparseposeError(f"{path}: member {name!r} has shape {shape}, expected {text}")
        elif w in dims and dims[w] != d:
            raise SparseposeError(
                f"{path}: member {name!r} has {d} along axis {axis} ({w}), but {w} = {dims[w]} elsewhere in the file"
            )
        else:
            dims[w] = d


def _data_offset(path: Path, info: zipfile.ZipInfo, head: _Header) -> int:
    """Absolute offset of the array data: local file header, name, extra field, npy header."""
    with open(path, "rb") as raw:
        raw.seek(info.header_offset)
        local = raw.read(_LOCAL_HEADER)
    if len(local) != _LOCAL_HEADER or local[:4] != _LOCAL_SIGNATURE:
        raise SparseposeError(f"{path}: member {info.filename!r} has a damaged local zip header")
    name_len = int.from_bytes(local[26:28], "little")
    extra_len = int.from_bytes(local[28:30], "little")
    offset = info.header_offset + _LOCAL_HEADER + name_len + extra_len + head.header_len
    if offset + info.file_size - head.header_len > path.stat().st_size:
        raise SparseposeError(f"{path}: member {info.filename!r} extends past the end of the file (truncated?)")
    return offset


def _map(path: Path, info: zipfile.ZipInfo, head: _Header) -> np.ndarray:
    offset = _data_offset(path, info, head)
    if math.prod(head.shape) == 0:
        return np.zeros(head.shape, dtype=head.dtype)
    return np.memmap(path, dtype=head.dtype, mode="r", offset=offset, shape=head.shape, order="C")


def _load(path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo, head: _Header) -> np.ndarray:
    """Read the member into one buffer of exactly the declared size (the CRC is checked at the end)."""
    arr = np.empty(head.shape, dtype=head.dtype)
    view = arr.reshape(-1).view(np.uint8)
    with zf.open(info) as fh:
        fh.read(head.header_len)
        got = 0
        while got < len(view):
            block = fh.read(min(1 << 20, len(view) - got))
            if not block:
                raise SparseposeError(f"{path}: member {info.filename!r} ends early (truncated?)")
            view[got : got + len(block)] = np.frombuffer(block, dtype=np.uint8)
            got += len(block)
        if fh.read(1):
            raise SparseposeError(f"{path}: member {info.filename!r} holds more data than its header declares")
    return arr


def _check_values(path: Path, name: str, rule: Member, arr: np.ndarray) -> None:
    """Finite and within [lo, hi], chunk by chunk along the first axis (memory stays bounded)."""
    if arr.dtype.kind != "f" and rule.lo is None and rule.hi is None:
        return
    if arr.size == 0:
        return
    flat = arr.reshape(arr.shape[0], -1) if arr.ndim > 1 else arr.reshape(-1, 1)
    step = max(1, _CHUNK // max(1, flat.shape[1]))
    for s in range(0, flat.shape[0], step):
        block = np.asarray(flat[s : s + step])
        if rule.finite and arr.dtype.kind == "f":
            bad = ~np.isfinite(block)
            if bad.any():
                i, j = np.argwhere(bad)[0]
                raise SparseposeError(
                    f"{path}: member {name!r} holds a non-finite value ({block[i, j]}) at {_index(arr, s + i, j)}"
                )
        for bound, cmp, word in ((rule.lo, np.less, "below"), (rule.hi, np.greater, "above")):
            if bound is not None:
                bad = cmp(block, bound)
                if bad.any():
                    i, j = np.argwhere(bad)[0]
                    raise SparseposeError(
                        f"{path}: member {name!r} holds {block[i, j]} at {_index(arr, s + i, j)}, {word} the "
                        f"allowed {bound:g}"
                    )


def _index(arr: np.ndarray, row: int, col: int) -> tuple[int, ...]:
    rest = np.unravel_index(col, arr.shape[1:]) if arr.ndim > 1 else ()
    return (int(row), *(int(r) for r in rest))


def _short(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text if len(text) <= 200 else text[:200] + "..."
