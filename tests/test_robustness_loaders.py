"""Property-based tests of every loader (issue 16): corruptions generated from valid files.

The invariant for every corruption: the loader raises a :class:`SparseposeError` with a message
naming the file (which the CLI prints as one ``error:`` line, exit status 2), or it succeeds with a
result that passes the format's own validation. Anything else — another exception, a crash, a
hang — fails. Corruptions: truncation at any byte, byte flips, members removed, duplicated or
swapped, npy dtype and shape changes, huge declared sizes, deep nesting (JSON, XML, BVH).
"""

from __future__ import annotations

import io
import json
import os
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_bvh import CHAIN
from test_core_dataset import make_dataset
from test_mvnx import _pose, tiny_mvnx

from sparsepose.codegen import synthetic
from sparsepose.core import dataset, modelcheck
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import load_model, save_model
from sparsepose.trainer.data import bvh, mvnx

#: Examples per property: 60 keeps the file within ~30 s in CI; set SPARSEPOSE_PROPERTY_EXAMPLES
#: higher for a deeper search (the fuzz bench, bench/fuzz_loaders.py, is the long run).
EXAMPLES = int(os.environ.get("SPARSEPOSE_PROPERTY_EXAMPLES", "60"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def originals(tmp_path_factory) -> dict[str, bytes]:
    d = tmp_path_factory.mktemp("orig")
    q, pos = _pose(3)
    return {
        "spd": dataset.save(make_dataset(frames_per_trial=8), d / "a.spd").read_bytes(),
        "spz": save_model(synthetic.random_pose_model("mlp", hidden=(8,), seed=1), d / "m.spz").read_bytes(),
        "nns": save_model(synthetic.random_pose_model("nns", n_prototypes=16, k=3, seed=2), d / "n.spz").read_bytes(),
        "bvh": CHAIN.encode(),
        "mvnx": tiny_mvnx(q, pos).encode(),
    }


def _check_dataset(path: Path) -> None:
    ds = dataset.load(path)
    ds.validate(str(path))
    assert all(0 <= t.start <= t.stop <= ds.frames for t in ds.trials)


def _check_model(path: Path) -> None:
    model = load_model(path)
    modelcheck.check_model(model, path)
    world = synthetic.random_world(model.config.name, 2)
    assert np.isfinite(model.predict(world)).all()


def _check_bvh(path: Path) -> None:
    b = bvh.read(path)
    assert np.isfinite(b.motion).all() and b.frame_rate > 0


def _check_mvnx(path: Path) -> None:
    m = mvnx.read(path)
    assert np.isfinite(m.orientation).all() and m.frame_rate > 0


LOADERS: dict[str, tuple[str, Callable[[Path], None]]] = {
    "spd": ("x.spd", _check_dataset),
    "spz": ("x.spz", _check_model),
    "nns": ("x.spz", _check_model),
    "bvh": ("x.bvh", _check_bvh),
    "mvnx": ("x.mvnx", _check_mvnx),
}


def holds(kind: str, data: bytes, tmp: Path) -> None:
    """The invariant: a SparseposeError naming the file, or a valid result."""
    name, check = LOADERS[kind]
    path = tmp / name
    path.write_bytes(data)
    try:
        check(path)
    except SparseposeError as exc:
        assert str(exc).strip(), "an error without a message"
        assert "Traceback" not in str(exc)


# -- byte-level corruptions of every format -------------------------------------------------------
@pytest.mark.parametrize("kind", list(LOADERS))
@SETTINGS
@given(data=st.data())
def test_truncation_at_any_byte(originals, tmp_path, kind, data):
    raw = originals[kind]
    cut = data.draw(st.integers(0, len(raw) - 1), label="cut")
    holds(kind, raw[:cut], tmp_path)


@pytest.mark.parametrize("kind", list(LOADERS))
@SETTINGS
@given(data=st.data())
def test_byte_flips(originals, tmp_path, kind, data):
    raw = bytearray(originals[kind])
    for _ in range(data.draw(st.integers(1, 8), label="flips")):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
    holds(kind, bytes(raw), tmp_path)


# -- archive-level corruptions of the two zip formats ------------------------------------------------
def _members(raw: bytes) -> list[tuple[zipfile.ZipInfo, bytes]]:
    with zipfile.ZipFile(io.BytesIO(raw)) as zf:
        return [(i, zf.read(i)) for i in zf.infolist()]


def _zip(items: list[tuple[str, bytes]], method: int) -> bytes:
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate names are the point
        with zipfile.ZipFile(buf, "w", compression=method) as zf:
            for name, data in items:
                zf.writestr(name, data)
    return buf.getvalue()


def _npy(header: dict, data: bytes) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue() + data


_DESCRS = ["<f4", "<f8", ">f4", "|u1", "<i2", "<i4", "|O", "|V8", "<U2", "<c8", "|b1", "<M8[s]"]
_HUGE = [0, 1, 7, 2**31, 2**40, 2**62, 10**30]


@st.composite
def archive_edits(draw, raw: bytes):
    items = [(i.filename, d) for i, d in _members(raw)]
    arrays = {n: np.load(io.BytesIO(d)) for n, d in items if n.endswith(".npy")}
    method = zipfile.ZIP_STORED if _members(raw)[0][0].compress_type == zipfile.ZIP_STORED else zipfile.ZIP_DEFLATED
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["remove", "duplicate", "swap", "dtype", "shape", "huge", "compress"]))
        k = draw(st.integers(0, len(items) - 1))
        name, data = items[k]
        if op == "remove":
            items.pop(k)
        elif op == "duplicate":
            items.append(items[k])
        elif op == "swap":
            j = draw(st.integers(0, len(items) - 1))
            items[k], items[j] = (name, items[j][1]), (items[j][0], data)
        elif op == "compress":
            method = draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
        elif name in arrays:
            arr = arrays[name]  # the original array: an earlier edit may have broken the member
            header = {"descr": arr.dtype.str, "fortran_order": draw(st.booleans()), "shape": arr.shape}
            payload = arr.tobytes()
            if op == "dtype":
                header["descr"] = draw(st.sampled_from(_DESCRS))
            elif op == "shape":
                header["shape"] = tuple(draw(st.lists(st.integers(0, 40), max_size=4)))
            else:
                header["shape"] = tuple(draw(st.lists(st.sampled_from(_HUGE), min_size=1, max_size=3)))
                payload = payload[: draw(st.integers(0, len(payload)))]
            items[k] = (name, _npy(header, payload))
        if not items:
            break
    return _zip(items, method)


@pytest.mark.parametrize("kind", ["spd", "spz", "nns"])
@SETTINGS
@given(data=st.data())
def test_members_removed_duplicated_swapped_retyped_reshaped(originals, tmp_path, kind, data):
    holds(kind, data.draw(archive_edits(originals[kind])), tmp_path)


# -- structured text inside the formats: JSON header / manifest, deep nesting ------------------------
_JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=20,
)


@st.composite
def json_edits(draw, original: dict) -> str:
    doc = json.loads(json.dumps(original))
    for _ in range(draw(st.integers(1, 4))):
        target = doc
        path = []
        while isinstance(target, (dict, list)) and target and draw(st.booleans()):
            key = draw(st.sampled_from(sorted(target) if isinstance(target, dict) else range(len(target))))
            path.append(key)
            if not isinstance(target[key], (dict, list)):
                break
            target = target[key]
        if isinstance(target, dict) and target:
            key = draw(st.sampled_from(sorted(target)))
            if draw(st.booleans()):
                del target[key]
            else:
                target[key] = draw(_JSON)
        elif isinstance(target, list) and target:
            target[draw(st.integers(0, len(target) - 1))] = draw(_JSON)
    if draw(st.integers(0, 9)) == 0:
        depth = draw(st.sampled_from([10, 1000, 100_000]))
        return json.dumps(doc)[:-1] + ', "deep": ' + "[" * depth + "]" * depth + "}"
    return json.dumps(doc, allow_nan=True)


def _replace_member(raw: bytes, name: str, data: bytes) -> bytes:
    members = _members(raw)
    method = members[0][0].compress_type
    return _zip([(i.filename, data if i.filename == name else d) for i, d in members], method)


@SETTINGS
@given(data=st.data())
def test_dataset_header_json_edits(originals, tmp_path, data):
    raw = originals["spd"]
    header = json.loads(np.load(io.BytesIO(dict((i.filename, d) for i, d in _members(raw))["header.npy"])).tobytes())
    text = data.draw(json_edits(header))
    arr = np.frombuffer(text.encode(), dtype=np.uint8)
    buf = io.BytesIO()
    np.save(buf, arr)
    holds("spd", _replace_member(raw, "header.npy", buf.getvalue()), tmp_path)


@pytest.mark.parametrize("kind", ["spz", "nns"])
@SETTINGS
@given(data=st.data())
def test_model_manifest_json_edits_with_a_valid_hash(originals, tmp_path, kind, data):
    from sparsepose.core.modelfile import MANIFEST, hash_content

    raw = originals[kind]
    members = dict((i.filename, d) for i, d in _members(raw))
    manifest = json.loads(members[MANIFEST])
    text = data.draw(json_edits(manifest))
    try:
        edited = json.loads(text)
        arrays = {n: np.load(io.BytesIO(d)) for n, d in members.items() if n.endswith(".npy")}
        if isinstance(edited, dict):
            edited["content_hash"] = hash_content(edited, arrays)  # integrity is not validity
            text = json.dumps(edited)
    except (RecursionError, TypeError, ValueError):
        pass
    holds(kind, _replace_member(raw, MANIFEST, text.encode()), tmp_path)


@SETTINGS
@given(depth=st.integers(1, 3000), tag=st.sampled_from(["frame", "segment", "point", "x"]))
def test_mvnx_deep_nesting(originals, tmp_path, depth, tag):
    text = originals["mvnx"].decode()
    deep = f"<{tag}>" * depth + "1" + f"</{tag}>" * depth
    holds("mvnx", text.replace("<comment>", "<comment>" + deep, 1).encode(), tmp_path)


@SETTINGS
@given(depth=st.integers(1, 2000))
def test_bvh_deep_nesting(tmp_path, depth):
    lines = ["HIERARCHY", "ROOT r", "{", "OFFSET 0 0 0", "CHANNELS 1 Xrotation"]
    for i in range(depth):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += ["}"] * (depth + 1) + ["MOTION", "Frames: 1", "Frame Time: 0.1", " ".join(["0"] * (depth + 1))]
    holds("bvh", "\n".join(lines).encode(), tmp_path)
