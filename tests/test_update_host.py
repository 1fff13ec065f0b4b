"""The host side of model updates: the codec against docs/protocol.md 3.12, and the error texts.

* the spec's tables (message types, MODEL_SLOTS layout, error codes) are parsed from
  docs/protocol.md and compared with ``host/protocol.py``'s constants, so neither drifts;
* request encoders and reply decoders round-trip, and malformed replies are refused;
* every update error code has a text that names the problem.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest

from sparsepose.host import protocol as P
from sparsepose.host import update as U

ROOT = Path(__file__).resolve().parents[1]


def _spec() -> str:
    text = (ROOT / "docs" / "protocol.md").read_text()
    start = text.index("### 3.12 Model update")
    return text[start : text.index("\n## 4.", start)]


def test_message_types_match_the_specification() -> None:
    rows = re.findall(r"^\| (0x0[A-F]) \| (MODEL_\w+) \| .* \| (\w+) \((0x8[A-F])\) \|$", _spec(), re.M)
    assert len(rows) == 5
    for req, name, reply_name, reply in rows:
        assert P.MsgType[name] == int(req, 16)
        assert P.REPLY_OF[P.MsgType[name]] == int(reply, 16)
        assert P.MsgType(int(reply, 16)).name == reply_name


def test_slot_table_layout_matches_the_specification() -> None:
    spec = _spec()
    section = spec[spec.index("| offset | size | field |") :]
    section = section[: section.index("\n\n")]
    rows = [(int(a), int(b)) for a, b in re.findall(r"^\| (\d+) \| (\d+) \|", section, re.M)]
    assert rows == [(f.offset, f.size) for f in P.SLOT_TABLE_LAYOUT.values()]
    assert P.SLOT_TABLE_SIZE == 132 == int(re.search(r"SLOT_TABLE \(0x8E, (\d+) bytes\)", spec).group(1))
    assert [(f.offset, f.size) for f in P.SLOT_ENTRY_LAYOUT.values()] == [(0, 1), (1, 1), (2, 2), (4, 4), (8, 32)]
    assert sum(f.size for f in P.SLOT_ENTRY_LAYOUT.values()) == 40
    assert int(re.search(r"MODEL_READY \((\d+) bytes\)", spec).group(1)) == 8 == struct.calcsize("<BBHI")
    assert int(re.search(r"MODEL_ACK \((\d+) bytes\)", spec).group(1)) == 8
    assert f"{P.MAX_CHUNK} on every port" in spec
    assert f"{P.MODEL_BEGIN_SIZE} bytes" in spec


def test_error_codes_match_the_specification() -> None:
    spec = _spec()
    table = spec[spec.index("| code | name | when |") :]
    rows = re.findall(r"^\| (\d+) \| (\w+) \|", table, re.M)
    assert len(rows) == 16
    for code, name in rows:
        assert P.ErrorCode[name] == int(code)
        assert int(code) in P.UPDATE_ERROR_CODES
        assert P.ErrorCode[name] in P.ERROR_TEXT and P.ErrorCode[name] in P.UPDATE_DETAIL_TEXT
    assert P.UPDATE_ERROR_CODES == frozenset(int(c) for c, _ in rows)


@pytest.mark.parametrize(
    ("code", "detail", "text"),
    [
        (P.ErrorCode.IMAGE_SIGNATURE, 1, "the signature does not verify with the device's key"),
        (P.ErrorCode.IMAGE_SIGNATURE, 2, "no signing key built in"),
        (P.ErrorCode.IMAGE_UNSIGNED, 0, "not signed"),
        (P.ErrorCode.IMAGE_HASH, 0, "SHA-512"),
        (P.ErrorCode.IMAGE_INCOMPLETE, 1200, "1200 bytes missing"),
        (P.ErrorCode.IMAGE_KIND, 1, "model kind (1: nns)"),
        (P.ErrorCode.IMAGE_ABI, 1, "ABI version is 1"),
        (P.ErrorCode.IMAGE_TARGET, 2, "another board"),
        (P.ErrorCode.IMAGE_TOO_BIG, 2, "workspace"),
        (P.ErrorCode.IMAGE_SELFTEST, 3, "self-test vector 3"),
        (P.ErrorCode.UPDATE_STATE, 1, "on trial: confirm or roll it back"),
        (P.ErrorCode.UPDATE_STATE, 5, "stream is running"),
        (P.ErrorCode.NO_STORE, 0, "no flash store"),
    ],
)
def test_refusals_name_the_problem(code: int, detail: int, text: str) -> None:
    err = P.DeviceError(code, P.MsgType.MODEL_COMMIT, detail)
    assert text in P.update_error_text(code, detail)
    assert text in err.describe()
    msg = str(U.UpdateRefused("socket://x", "MODEL_COMMIT", err))
    assert msg.startswith("MODEL_COMMIT: the device at socket://x refused the image: ") and text in msg


def test_bad_fields_of_model_requests_are_named() -> None:
    assert "op is not 0..2" in P.DeviceError(P.ErrorCode.BAD_INPUT, P.MsgType.MODEL_SLOTS, 101).describe()
    assert "reserved field" in P.DeviceError(P.ErrorCode.BAD_INPUT, P.MsgType.MODEL_BEGIN, 102).describe()
    spec = _spec()
    assert "op above 2 (`BAD_INPUT` 101)" in spec and "is not 0 (`BAD_INPUT` 102)" in spec.replace("\n   ", " ")


def test_every_update_code_and_detail_has_a_text() -> None:
    for code, details in P.UPDATE_DETAIL_TEXT.items():
        for detail in list(details) + [0, 7]:
            text = P.update_error_text(code, detail)
            assert text and "{" not in text


def test_requests_encode_as_the_specification_says() -> None:
    header = bytes(range(256))
    begin = P.pack_model_begin(header, 45)
    assert len(begin) == 260 and begin[:4] == struct.pack("<HH", 45, 0) and begin[4:] == header
    with pytest.raises(ValueError):
        P.pack_model_begin(header[:255])
    with pytest.raises(ValueError):
        P.pack_model_begin(header, 70000)
    data = P.pack_model_data(0x01020304, b"\xaa" * P.MAX_CHUNK)
    assert data[:4] == b"\x04\x03\x02\x01" and len(data) == 500 <= P.MAX_PAYLOAD
    with pytest.raises(ValueError):
        P.pack_model_data(0, b"")
    assert P.pack_model_confirm(b"\x11" * 32) == b"\x11" * 32
    with pytest.raises(ValueError):
        P.pack_model_confirm(b"\x11" * 31)
    assert P.pack_model_slots(P.SlotOp.ROLLBACK) == b"\x02\x00\x00\x00"
    assert [op.value for op in P.SlotOp] == [0, 1, 2]


def _table(**change) -> P.SlotTable:
    base = dict(
        active=1,
        state=1,
        fallback=0,
        flags=P.SLOTS_FLAG_STORE | P.SLOTS_FLAG_KEY,
        confirm_ms_left=29_500,
        boot_count=7,
        entries=(
            P.SlotEntry(1, 0, 0, "00" * 32),
            P.SlotEntry(1, 1, 204_800, "ab" * 32),
            P.SlotEntry(2, 0, 0, "00" * 32),
        ),
    )
    base.update(change)
    return P.SlotTable(**base)  # type: ignore[arg-type]


def test_replies_round_trip() -> None:
    t = _table()
    raw = P.pack_slot_table(t)
    assert len(raw) == 132 and raw[:4] == bytes([1, 1, 0, 3])
    assert raw[12 + 40 + 4 : 12 + 40 + 8] == struct.pack("<I", 204_800)
    back = P.unpack_slot_table(raw)
    assert back == t and back.on_trial and back.active_entry.model_hash == "ab" * 32
    j = back.to_json()
    assert j["active"] == "A" and j["state"] == "trial" and j["slots"]["B"]["status"] == "invalid"
    assert j["slots"]["A"]["kind"] == "nns" and j["key"] and not j["rolled_back"]
    ready = P.ModelReady(2, 496, 76_000)
    assert P.unpack_model_ready(P.pack_model_ready(ready)) == ready
    ack = P.ModelAck(992, 76_000)
    assert P.unpack_model_ack(P.pack_model_ack(ack)) == ack


@pytest.mark.parametrize(
    "payload",
    [
        P.pack_slot_table(_table())[:-1],
        P.pack_slot_table(_table(active=3)),
        P.pack_slot_table(_table(state=2)),
        P.pack_slot_table(_table(fallback=9)),
        P.pack_slot_table(_table(entries=(P.SlotEntry(5, 0, 0, "00" * 32),) * 3)),
    ],
)
def test_malformed_slot_tables_are_refused(payload: bytes) -> None:
    with pytest.raises(P.FrameError):
        P.unpack_slot_table(payload)


@pytest.mark.parametrize(
    ("unpack", "payload"),
    [
        (P.unpack_model_ready, struct.pack("<BBHI", 0, 0, 496, 10)),  # slot 0 is the factory model
        (P.unpack_model_ready, struct.pack("<BBHI", 1, 0, 0, 10)),
        (P.unpack_model_ready, struct.pack("<BBHI", 1, 0, 509, 10)),
        (P.unpack_model_ready, b"\x01" * 7),
        (P.unpack_model_ack, struct.pack("<II", 11, 10)),
        (P.unpack_model_ack, b"\x00" * 9),
    ],
)
def test_malformed_ready_and_ack_are_refused(unpack, payload: bytes) -> None:
    with pytest.raises(P.FrameError):
        unpack(payload)


def test_info_flag_bit_0_announces_model_updates() -> None:
    import test_info_layout as T

    assert not P.unpack_info(P.pack_info(T._info(flags=0))).model_update
    assert P.unpack_info(P.pack_info(T._info(flags=1))).model_update
    assert not P.unpack_info(P.pack_info(T._info(flags=2))).model_update


def test_slot_table_text_names_every_model() -> None:
    lines = U.describe_table(_table())
    assert "active A (trial, 29500 ms left to confirm), fallback factory, boot count 7" in lines[0]
    assert any(line.strip().startswith("* A") and "nns, 204800 bytes, " + "ab" * 32 in line for line in lines)
    assert any("B" in line and "invalid" in line for line in lines)


# ------------------------------------------------------------------------------ the command line
@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from sparsepose.codegen import golden, image, synthetic
    from sparsepose.core.keys import generate
    from sparsepose.core.modelfile import save_model

    d = tmp_path_factory.mktemp("update-cli")
    model = synthetic.random_pose_model("mlp", hidden=(8,), seed=3)
    spz = d / "m.spz"
    save_model(model, spz)
    key, pub = generate(d / "key")
    img = image.build_image(golden.integer_model(model))
    (d / "model.img").write_bytes(img)
    flipped = bytearray(img)
    flipped[-3] ^= 0x10
    (d / "flipped.img").write_bytes(bytes(flipped))
    (d / "corrupt.spz").write_bytes(spz.read_bytes()[:-40])
    return {"spz": spz, "key": key, "pub": pub, "img": d / "model.img", "flipped": d / "flipped.img", "dir": d}


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    from sparsepose.cli import main

    rc = main(list(argv))
    return rc, capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (("{spz}", "--device", "/dev/null"), "--key KEY is needed to sign the image"),
        (("{spz}", "--device", "/dev/null", "--key", "{pub}"), "is a public key"),
        (("{spz}", "--device", "/dev/null", "--key", "{spz}"), "is not an unencrypted PEM key"),
        (("{dir}/corrupt.spz", "--device", "/dev/null", "--key", "{key}"), "corrupt.spz"),
        (("{dir}/none.spz", "--device", "/dev/null", "--key", "{key}"), "does not exist"),
        (("{flipped}", "--device", "/dev/null"), "does not match its SHA-512 digest"),
        (("{img}", "--device", "/dev/null", "--key", "{key}"), "drop --key"),
        (("{spz}", "--device", "/dev/null", "--key", "{key}", "--board", "host"), "--board: for firmware flashing"),
        (("--device", "/dev/null", "--key", "{key}"), "needs the model to send"),
        (("{spz}", "--no-confirm"), "--no-confirm and --json are for a model update"),
        (("{spz}", "--key", "{key}", "--board", "host"), "--key: with --model"),
    ],
)
def test_flash_device_refuses_bad_input(files, capsys, argv: tuple[str, ...], message: str) -> None:
    rc, err = _cli(capsys, "flash", *(a.format(**files) for a in argv))
    assert rc == 2 and err.startswith("error: ") and message in err and "Traceback" not in err


@pytest.mark.parametrize(
    "argv",
    [
        ("device", "start", "--model", "{spz}", "--key", "{img}", "--build-dir", "{dir}/b"),
        ("flash", "--model", "{spz}", "--board", "mps2-an386", "--gdb", "127.0.0.1:1", "--key", "{img}"),
    ],
)
def test_a_key_for_the_build_that_is_not_ed25519_is_refused_before_make(files, capsys, argv) -> None:
    import shutil

    if "mps2-an386" in argv and shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("needs arm-none-eabi-gcc (the toolchain is checked before the key)")
    rc, err = _cli(capsys, *(a.format(**files) for a in argv))
    assert rc == 2 and "model.img is not a PEM Ed25519 key" in err
    assert not (files["dir"] / "b").exists()


def test_flash_device_on_a_missing_link_is_an_error(files, capsys) -> None:
    rc, err = _cli(capsys, "flash", str(files["spz"]), "--device", "socket://127.0.0.1:1", "--key", str(files["key"]))
    assert rc == 2 and err.startswith("error: ")


def test_pubkey_option_checks_the_key(files) -> None:
    from sparsepose.codegen import build
    from sparsepose.core.errors import SparseposeError

    assert build.pubkey_options(None) == {}
    assert build.pubkey_options(files["pub"]) == {"PUBKEY": str(files["pub"].resolve())}
    with pytest.raises(SparseposeError, match="not a PEM Ed25519 key"):
        build.pubkey_options(files["img"])


# ------------------------------------------------------------------------------ on the host device
@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tiny MLP's host device with the key ``powercut-key.pub`` built in (the power-cut test's
    build, shared), one without a key, and an update of the same shape."""
    import link_fixtures as testing

    from sparsepose.codegen import synthetic
    from sparsepose.core.keys import generate
    from sparsepose.core.modelfile import save_model
    from sparsepose.host import emulator

    folder = testing.shared_folder(tmp_path_factory)
    key = folder / "powercut-key"
    if not key.exists():
        generate(key)
    factory = testing.tiny_model(folder)
    other = folder / "update-cli-x.spz"
    if not other.exists():
        save_model(synthetic.random_pose_model("mlp", "D", hidden=(16, 8), pelvis_inclination=False, seed=21), other)
    stranger, _ = generate(tmp_path_factory.mktemp("stranger") / "key")
    return {
        "binary": emulator.build_device(factory, "host", folder / "build", pubkey=f"{key}.pub"),
        "nokey": testing.built_device(factory, "host", folder),
        "factory": factory,
        "model": other,
        "key": key,
        "stranger": stranger,
        "data": testing.tiny_dataset(folder),
    }


@pytest.fixture
def device_url(keyed, tmp_path: Path):
    from sparsepose.host.powercut import HostDevice

    host = HostDevice(keyed["binary"], tmp_path / "flash.bin")
    dev, client = host.start()
    client.close()
    try:
        yield dev.url
    finally:
        dev.stop()


def _out(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    from sparsepose.cli import main

    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.mark.slow
def test_flash_device_updates_then_info_and_verify_see_the_new_model(keyed, device_url, capsys) -> None:
    import json

    from sparsepose.core.modelfile import load_model

    new = load_model(keyed["model"]).content_hash
    rc, out, _ = _out(capsys, "device", "info", device_url)
    assert rc == 0 and "slots: active factory (confirmed)" in out and "A       empty" in out
    rc, out, err = _out(capsys, "flash", str(keyed["model"]), "--device", device_url, "--key", str(keyed["key"]))
    assert rc == 0, err
    assert "into slot A" in out and f"model {new[:16]} confirmed" in out and "* A       mlp" in out
    rc, out, _ = _out(capsys, "device", "info", device_url, "--json")
    info = json.loads(out)
    assert info["model_hash"] == new and info["slots"]["active"] == "A" and info["slots"]["state"] == "confirmed"
    assert info["slots"]["slots"]["A"]["model_hash"] == new
    rc, out, err = _out(capsys, "verify", device_url, "--model", str(keyed["model"]), "--frames", "20", "--json")
    assert rc == 0 and json.loads(out)["bit_exact"], err
    rc, out, _ = _out(
        capsys,
        "flash",
        str(keyed["factory"]),
        "--device",
        device_url,
        "--key",
        str(keyed["key"]),
        "--no-confirm",
        "--json",
    )
    j = json.loads(out)
    assert rc == 0 and j["slot"] == "B" and not j["confirmed"] and j["slots"]["state"] == "trial"
    assert j["slots"]["fallback"] == "A" and 0 < j["slots"]["confirm_ms_left"] <= 30_000


@pytest.mark.slow
def test_refusals_exit_2_and_the_old_model_keeps_answering(keyed, device_url, capsys) -> None:
    import json

    rc, out, _ = _out(capsys, "device", "info", device_url, "--json")
    before = json.loads(out)["model_hash"]
    rc, _, err = _out(capsys, "flash", str(keyed["model"]), "--device", device_url, "--key", str(keyed["stranger"]))
    assert rc == 2 and err.startswith("error: MODEL_COMMIT: the device at ")
    assert "refused the image: the signature does not verify with the device's key (ERROR IMAGE_SIGNATURE" in err
    rc, out, _ = _out(capsys, "device", "info", device_url, "--json")
    assert json.loads(out)["model_hash"] == before and json.loads(out)["slots"]["slots"]["A"]["status"] == "invalid"


@pytest.mark.slow
def test_a_device_without_a_key_or_without_updates_says_so(keyed, capsys, tmp_path: Path) -> None:
    from sparsepose.host.powercut import HostDevice

    host = HostDevice(keyed["nokey"], tmp_path / "flash.bin")
    dev, client = host.start()
    client.close()
    try:
        rc, _, err = _out(capsys, "flash", str(keyed["model"]), "--device", dev.url, "--key", str(keyed["key"]))
        assert rc == 2 and "the device has no signing key built in (build it with --key KEY.pub)" in err
    finally:
        dev.stop()
    url = f"inproc://{keyed['factory']}"  # the in-process device links no update part
    rc, out, _ = _out(capsys, "device", "info", url)
    assert rc == 0 and "no model update support" in out
    rc, _, err = _out(capsys, "flash", str(keyed["model"]), "--device", url, "--key", str(keyed["key"]))
    assert rc == 2 and "has no model update support (INFO flags bit 0 is clear)" in err


@pytest.mark.slow
def test_device_slots_confirms_after_your_own_verify(keyed, device_url, capsys) -> None:
    import json

    from sparsepose.core.modelfile import load_model

    new = load_model(keyed["model"]).content_hash
    rc, _, err = _out(capsys, "device", "slots", device_url, "--confirm")
    assert rc == 2 and "no model is on trial" in err
    argv = ("flash", str(keyed["model"]), "--device", device_url, "--key", str(keyed["key"]), "--no-confirm")
    assert _out(capsys, *argv)[0] == 0
    rc, out, _ = _out(capsys, "verify", device_url, "--model", str(keyed["model"]), "--frames", "10", "--json")
    assert rc == 0 and json.loads(out)["bit_exact"]
    rc, out, _ = _out(capsys, "device", "slots", device_url, "--confirm", "--json")
    t = json.loads(out)
    assert rc == 0 and (t["active"], t["state"], t["slots"]["A"]["model_hash"]) == ("A", "confirmed", new)
    rc, _, err = _out(capsys, "device", "slots", device_url, "--rollback")
    assert rc == 2 and "refused the request: no model is on trial to roll back (ERROR UPDATE_STATE, detail 4)" in err
    rc, out, _ = _out(capsys, "device", "slots", device_url, "--factory")
    from sparsepose.codegen import golden, image

    payload = len(image.build_image(golden.integer_model(load_model(keyed["model"])))) - image.HEADER_SIZE
    assert rc == 0 and "active factory (confirmed)" in out and f"A       mlp, {payload} bytes, {new}" in out


@pytest.mark.slow
def test_update_checks_the_trial_and_rolls_it_back_when_the_check_fails(keyed, tmp_path: Path) -> None:
    from sparsepose.codegen import golden, image
    from sparsepose.core.errors import SparseposeError
    from sparsepose.core.keys import load_private
    from sparsepose.core.modelfile import load_model
    from sparsepose.host import protocol as P
    from sparsepose.host import verify as V
    from sparsepose.host.powercut import HostDevice

    model = load_model(keyed["model"])
    img = image.build_image(golden.integer_model(model), private_key=load_private(keyed["key"]))
    frames = V.load_check_frames(model, str(keyed["data"]), 10)
    dev, client = HostDevice(keyed["binary"], tmp_path / "flash.bin").start()
    try:
        seen: list[tuple[bool, str]] = []

        def failing(c) -> None:
            t = U.slots(c)
            seen.append((t.on_trial, t.active_entry.model_hash))
            raise SparseposeError("the owner's check failed")

        with pytest.raises(SparseposeError, match="the owner's check failed"):
            U.update(client, img, check=failing)
        assert seen == [(True, model.content_hash)]
        t = U.slots(client)
        assert t.active == 0 and not t.on_trial and t.flags & P.SLOTS_FLAG_ROLLED_BACK

        def verified(c) -> None:
            result = V.verify(c, model, frames, pings=1)
            if not (result["passed"] and result["bit_exact"]):
                raise SparseposeError(f"verify failed: {result['failures']}")

        res = U.update(client, img, check=verified)
        assert res.confirmed and res.table.active_entry.model_hash == model.content_hash
        assert not res.table.on_trial and client.hello().model_hash == model.content_hash
    finally:
        client.close()
        dev.stop()
