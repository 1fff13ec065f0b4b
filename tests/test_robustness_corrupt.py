"""Crafted archives: helpers that rebuild a valid ``.spd``/``.spz`` with members changed, and the
checks of :mod:`sparsepose.core.npzcheck` on each class of damage (the dataset reader here; the
model reader in test_robustness_model.py, random corruptions in test_robustness_loaders.py)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from test_core_dataset import make_dataset

from sparsepose.core import dataset, npzcheck, resources
from sparsepose.core.errors import SparseposeError


def members(path: Path) -> list[tuple[zipfile.ZipInfo, bytes]]:
    with zipfile.ZipFile(path) as zf:
        return [(i, zf.read(i)) for i in zf.infolist()]


def write_members(path: Path, items: list[tuple[str, bytes]], compress: bool = False) -> Path:
    """A zip of (name, bytes) in order; duplicates are written as given (zipfile warns, we want them)."""
    import warnings

    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with zipfile.ZipFile(path, "w", compression=method) as zf:
            for name, data in items:
                zf.writestr(name, data)
    return path


def npy_bytes(header: dict, data: bytes) -> bytes:
    """An .npy member with an arbitrary (possibly lying) header dictionary and raw data."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + data


def npy_of(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def replaced(src: Path, dst: Path, changes: dict[str, bytes | None], compress: bool = False) -> Path:
    """``src`` with members replaced (bytes) or removed (None); new names are appended."""
    items = [(i.filename, d) for i, d in members(src) if changes.get(i.filename, d) is not None]
    items = [(n, changes.get(n, d) or d) for n, d in items]
    items += [(n, d) for n, d in changes.items() if d is not None and n not in {i for i, _ in items}]
    return write_members(dst, items, compress=compress)


@pytest.fixture
def spd(tmp_path: Path) -> Path:
    return dataset.save(make_dataset(), tmp_path / "good.spd")


def _load_error(path: Path) -> str:
    with pytest.raises(SparseposeError) as err:
        dataset.load(path)
    return str(err.value)


def test_object_dtype_member_is_refused_before_mapping(spd, tmp_path):
    # The segfault of issue 16: an object-dtype quat member used to be memory-mapped as pointers.
    frames = dataset.load(spd).frames
    bad = npy_bytes({"descr": "|O", "fortran_order": False, "shape": (frames, 23, 4)}, b"\x41" * (frames * 92 * 8))
    msg = _load_error(replaced(spd, tmp_path / "obj.spd", {"quat.npy": bad}))
    assert "quat.npy" in msg and "dtype" in msg


@pytest.mark.parametrize("descr", ["<f8", ">f4", "|V16", [("a", "<f4"), ("b", "<f4")], "<U4", "<c8"])
def test_wrong_dtypes_are_refused(spd, tmp_path, descr):
    frames = dataset.load(spd).frames
    dt = np.dtype(descr)
    bad = npy_bytes(
        {"descr": np.lib.format.dtype_to_descr(dt), "fortran_order": False, "shape": (frames, 23, 4)},
        b"\0" * (frames * 92 * dt.itemsize),
    )
    assert "dtype" in _load_error(replaced(spd, tmp_path / "dt.spd", {"quat.npy": bad}))


def test_fortran_order_and_huge_shapes_are_refused(spd, tmp_path):
    frames = dataset.load(spd).frames
    fortran = npy_bytes({"descr": "<f4", "fortran_order": True, "shape": (frames, 23, 4)}, b"\0" * (frames * 368))
    assert "Fortran" in _load_error(replaced(spd, tmp_path / "f.spd", {"quat.npy": fortran}))
    huge = npy_bytes({"descr": "<f4", "fortran_order": False, "shape": (10**12, 23, 4)}, b"\0" * 368)
    assert "declares shape" in _load_error(replaced(spd, tmp_path / "h.spd", {"quat.npy": huge}))
    neg = npy_bytes({"descr": "<f4", "fortran_order": False, "shape": (-1, 23, 4)}, b"")
    assert "quat.npy" in _load_error(replaced(spd, tmp_path / "n.spd", {"quat.npy": neg}))


def test_symbolic_frame_count_must_agree(spd, tmp_path):
    ds = dataset.load(spd, mmap=False)
    short = npy_of(np.asarray(ds.position[:-1]))
    msg = _load_error(replaced(spd, tmp_path / "pos.spd", {"position.npy": short}))
    assert "position.npy" in msg and "F" in msg
    three = npy_of(np.zeros((3, 23, 3), np.float32))
    assert "offsets.npy" in _load_error(replaced(spd, tmp_path / "off.spd", {"offsets.npy": three}))


def test_members_missing_duplicated_extra_or_compressed(spd, tmp_path):
    assert "missing npose.npy" in _load_error(replaced(spd, tmp_path / "m.spd", {"npose.npy": None}))
    items = [(i.filename, d) for i, d in members(spd)]
    dup = write_members(tmp_path / "d.spd", items + [items[1]])
    assert "appears twice" in _load_error(dup)
    extra = replaced(spd, tmp_path / "x.spd", {"evil.npy": npy_of(np.zeros(3, np.float32))})
    assert "unexpected member 'evil.npy'" in _load_error(extra)
    deflated = write_members(tmp_path / "z.spd", items, compress=True)
    assert "compressed" in _load_error(deflated)


def test_non_finite_and_out_of_range_contents(spd, tmp_path):
    ds = dataset.load(spd, mmap=False)
    pos = np.array(ds.position)
    pos[5, 1] = np.inf
    msg = _load_error(replaced(spd, tmp_path / "p.spd", {"position.npy": npy_of(pos)}))
    assert "non-finite" in msg and "(5, 1)" in msg
    off = np.array(ds.offsets)
    off[1, 4, 2] = 1e6
    assert "above the allowed 10" in _load_error(replaced(spd, tmp_path / "o.spd", {"offsets.npy": npy_of(off)}))


def _with_header(spd: Path, dst: Path, text: str) -> Path:
    raw = np.frombuffer(text.encode(), dtype=np.uint8)
    return replaced(spd, dst, {"header.npy": npy_of(raw)})


@pytest.mark.parametrize(
    ("edit", "expect"),
    [
        (lambda h: h.update(frame_rate="fast"), "frame_rate"),
        (lambda h: h.update(frame_rate=-3), "frame_rate"),
        (lambda h: h.update(subjects="anna"), "subjects"),
        (lambda h: h.update(subjects=["anna", "anna"]), "twice"),
        (lambda h: h.update(trials={}), "trials"),
        (lambda h: h["trials"][0].update(start="0"), "'start' must be an integer"),
        (lambda h: h["trials"][0].update(stop=10**9), "outside the file's"),
        (lambda h: h["trials"][1].update(subject=7), "names subject 7"),
        (lambda h: h["trials"][1].update(subject=True), "'subject' must be an integer"),
        (lambda h: h["trials"][1].update(extra=1), "unknown field"),
        (lambda h: h.update(meta=[1, 2]), "meta"),
        (lambda h: h.update(version=True), "version"),
    ],
)
def test_header_fields_are_type_checked(spd, tmp_path, edit, expect):
    import json

    with zipfile.ZipFile(spd) as zf:
        header = json.loads(np.load(io.BytesIO(zf.read("header.npy"))).tobytes())
    edit(header)
    assert expect in _load_error(_with_header(spd, tmp_path / "h.spd", json.dumps(header)))


def test_header_json_deep_nesting_and_nan_constants(spd, tmp_path):
    assert "not valid JSON" in _load_error(_with_header(spd, tmp_path / "deep.spd", "[" * 100_000 + "]" * 100_000))
    assert "not valid JSON" in _load_error(_with_header(spd, tmp_path / "nan.spd", '{"frame_rate": NaN}'))


def test_npose_must_be_unit_quaternions(spd, tmp_path):
    ds = dataset.load(spd, mmap=False)
    npose = np.array(ds.npose)
    npose[0, 3] = (0.5, 0, 0, 0)
    assert "npose" in _load_error(replaced(spd, tmp_path / "np.spd", {"npose.npy": npy_of(npose)}))


def test_memory_limit_refuses_large_in_memory_reads(spd, monkeypatch):
    monkeypatch.setenv(resources.ENV_VAR, "1K")
    with pytest.raises(SparseposeError, match="memory limit"):
        dataset.load(spd, mmap=False)
    assert dataset.load(spd, mmap=True).frames == 200  # mapped, not allocated


def test_schema_symbols_given_by_the_caller(tmp_path):
    path = write_members(tmp_path / "a.npz", [("a.npy", npy_of(np.zeros((2, 3), np.float32)))])
    schema = npzcheck.Schema("test", {"a.npy": npzcheck.Member(("<f4",), ("N", 3))})
    assert npzcheck.read_archive(path, schema).dims == {"N": 2}
    with pytest.raises(SparseposeError, match="N = 5 elsewhere"):
        npzcheck.read_archive(path, schema, dims={"N": 5})


def test_resources_parse_and_check(monkeypatch):
    assert resources.parse_size("512M") == 512 << 20 and resources.parse_size("1.5G") == 3 << 29
    for bad in ("lots", "-1G", "0"):
        with pytest.raises(SparseposeError, match=resources.ENV_VAR):
            resources.parse_size(bad)
    monkeypatch.setenv(resources.ENV_VAR, "1G")
    assert resources.memory_limit() == 1 << 30
    resources.check_memory(1 << 29, "half a gig")
    with pytest.raises(SparseposeError, match=r"needs about 2\.0 GiB, more than the memory limit of 1\.0 GiB"):
        resources.check_memory(2 << 30, "two gigs")
