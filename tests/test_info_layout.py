"""The INFO payload: one field table (host/protocol.py INFO_FIELDS), read back from the real device.

* the table's offsets and sizes are the ones docs/protocol.md 3.1 documents;
* every field lands where the table says (Python packs a distinct value into each, one at a time);
* the host-build device (firmware/src/protocol_device.c, offsets from the generated sp_scheme.h)
  writes every field as the table says: C writes, Python reads, field by field, for an MLP and an
  NNS model, and the payload re-packs to the same bytes.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from sparsepose.codegen import codegen, golden, synthetic
from sparsepose.core.body import SEGMENTS
from sparsepose.core.modelfile import save_model
from sparsepose.core.quantisation import MODEL_KIND_IDS, Q_FRAC_BITS
from sparsepose.host import protocol as P

ROOT = Path(__file__).resolve().parents[1]


def _doc_rows(table_heading: str) -> list[tuple[int, int]]:
    text = (ROOT / "docs" / "protocol.md").read_text()
    section = text[text.index(table_heading) :]
    section = section[: section.index("\n\n", section.index("| offset |"))]
    return [(int(m.group(1)), int(m.group(2))) for m in re.finditer(r"^\| (\d+) \| (\d+) \|", section, re.M)]


def test_table_matches_the_specification() -> None:
    rows = _doc_rows("### 3.1 HELLO → INFO")
    assert rows == [(f.offset, f.size) for f in P.INFO_LAYOUT.values()]
    assert P.INFO_SIZE == sum(size for _, size in rows) == 162
    half = P.INFO_HALF_LAYOUT
    assert P.INFO_LAYOUT["upper"].size == P.INFO_LAYOUT["lower"].size == sum(f.size for f in half.values()) == 22
    assert [(f.offset, f.size) for f in half.values()] == [(0, 1), (1, 1), (2, 1), (3, 1), (4, 2), (6, 16)]


def _info(**change: object) -> P.DeviceInfo:
    from link_fixtures import sample_device_info

    return sample_device_info(**change)


#: one distinct value per field; the bytes each must change (relative to the field's offset)
POKES = {
    "protocol_version": (dict(protocol_version=7), b"\x07"),
    "flags": (dict(flags=0x5A), b"\x5a"),
    "max_payload": (dict(max_payload=0x1234), b"\x34\x12"),
    "cpu_hz": (dict(cpu_hz=0x01020304), b"\x04\x03\x02\x01"),
    "firmware_version": (dict(firmware_version="9.8.7"), b"9.8.7"),
    "build_target": (dict(build_target="mps2-an386"), b"mps2-an386"),
    "model_hash": (dict(model_hash="cd" * 32), b"\xcd" * 32),
    "kind": (dict(kind="nns"), b"\x01"),
    "q_frac_bits": (dict(q_frac_bits=13), b"\x0d"),
    "n_sensors": (dict(sensor_segments=("Pelvis", "Head")), b"\x02"),
    "pelvis_inclination": (dict(pelvis_inclination=True), b"\x01"),
    "cycle_unit": (dict(cycle_unit="instructions"), b"\x02"),
    "sensor_segments": (dict(sensor_segments=("Head",)), bytes([SEGMENTS.index("Head")])),
    "config_name": (dict(config_name="custom"), b"custom"),
    "upper": (dict(halves={"upper": P.HalfShape(3, 2, 0, 0, ()), "lower": P.HalfShape(1, 2, 0, 0, ())}), b"\x03"),
    "lower": (
        dict(halves={"upper": P.HalfShape(1, 2, 0, 0, ()), "lower": P.HalfShape(1, 2, 9, 0, ())}),
        b"\x01\x02\x00\x09",
    ),
}


#: a second sensor also fills a segment slot
ALSO_CHANGES = {"n_sensors": ("sensor_segments",)}


def test_every_field_lands_at_its_offset() -> None:
    base = P.pack_info(_info())
    assert set(POKES) | {"reserved"} == set(P.INFO_LAYOUT)
    for name, (change, want) in POKES.items():
        f = P.INFO_LAYOUT[name]
        raw = P.pack_info(_info(**change))
        changed = [i for i in range(P.INFO_SIZE) if raw[i] != base[i]]
        allowed = [P.INFO_LAYOUT[n] for n in (name, *ALSO_CHANGES.get(name, ()))]
        assert changed and all(any(g.offset <= i < g.offset + g.size for g in allowed) for i in changed), name
        assert raw[f.offset : f.offset + len(want)] == want, name
        assert P.pack_info(P.unpack_info(raw)) == raw, name


# ------------------------------------------------------------------------------- C writes


def _firmware_version() -> str:
    text = (ROOT / "firmware" / "include" / "sp_protocol_device.h").read_text()
    m = re.search(r'#define SP_FIRMWARE_VERSION\s+"([^"]+)"', text)
    assert m
    return m.group(1)


@pytest.fixture(scope="module", params=["mlp", "nns"])
def device_info(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """(model, raw INFO payload) from the host-build device app for that model."""
    if shutil.which("make") is None or shutil.which("gcc") is None:
        pytest.skip("no gcc/make")
    from sparsepose.host import emulator
    from sparsepose.host.client import DeviceClient
    from sparsepose.host.transports import open_transport

    tmp = tmp_path_factory.mktemp(f"info-{request.param}")
    if request.param == "mlp":
        model = synthetic.random_pose_model("mlp", config="D", hidden=(20, 12), seed=11)
    else:
        model = synthetic.random_pose_model("nns", config="A", n_prototypes=40, k=5, pelvis_inclination=False, seed=12)
    path = save_model(model, tmp / f"{request.param}.spz")
    binary = emulator.build_device(path, "host", tmp / "build")
    with emulator.start_device(binary, "host", "serial", tcp=True) as dev:
        client = DeviceClient(open_transport(dev.url), timeout=2.0, retries=2)
        try:
            frame = client.request(P.MsgType.HELLO)
        finally:
            client.close()
    return model, frame.payload


def test_device_writes_every_field(device_info: tuple) -> None:
    model, raw = device_info
    im = golden.integer_model(model)
    assert len(raw) == P.INFO_SIZE
    info = P.unpack_info(raw)
    values = dict(zip((n for n, _ in P.INFO_FIELDS), P._INFO.unpack(raw), strict=True))
    segs = [SEGMENTS.index(s) for s in model.config.segments]
    expect = {
        "protocol_version": P.PROTOCOL_VERSION,
        "flags": P.INFO_FLAG_MODEL_UPDATE,  # the host port has a store: the update engine is linked
        "max_payload": P.MAX_PAYLOAD,
        "cpu_hz": 0,
        "firmware_version": _firmware_version().encode().ljust(16, b"\0"),
        "build_target": b"host".ljust(16, b"\0"),
        "model_hash": bytes.fromhex(model.content_hash),
        "kind": MODEL_KIND_IDS[model.kind],
        "q_frac_bits": Q_FRAC_BITS,
        "n_sensors": len(segs),
        "pelvis_inclination": int(model.pelvis_inclination),
        "cycle_unit": 1,
        "reserved": 0,
        "sensor_segments": bytes(segs + [0xFF] * (P.INFO_SEGMENT_SLOTS - len(segs))),
        "config_name": str(model.config.name).encode().ljust(16, b"\0"),
    }
    for name, want in expect.items():
        assert values[name] == want, name
    for h, name in zip(im.halves, ("upper", "lower"), strict=True):
        dims = codegen.layer_dims(h)
        n_protos = 0 if h.proto_in is None else int(h.proto_in.shape[0])
        k = h.k if n_protos else 0
        nf, no, nd, kk, npro, *d = P._HALF.unpack(values[name])
        assert (nf, no, nd, kk, npro) == (h.n_features, h.n_outputs, len(dims), k, n_protos), name
        assert list(d) == dims + [0] * (P.INFO_MAX_DIMS - len(dims)), name
        assert info.halves[name] == P.HalfShape(h.n_features, h.n_outputs, k, n_protos, tuple(dims))
    assert info.model_hash == model.content_hash and info.kind == model.kind
    assert P.pack_info(info) == raw  # and back: Python writes the same bytes
