"""The update engine in the firmware (firmware/src/sp_update.c, docs/protocol.md 3.12) on real devices.

The devices are the host port built with ASan/UBSan and a public key (``PUBKEY=``), its flash store
in a file (``--flash``), and (one test) the Cortex-M4 board mps2-an386 under qemu. The images come
from ``codegen/image.py``; the bad ones are built here field by field from the layout of its
docstring and signed with the test's own Ed25519 key (``cryptography``), so each is refused for the
one reason it was made for. After every refusal the model that was active still answers, bit-exact
with the golden integer model.
"""

from __future__ import annotations

import hashlib
import shutil
import struct
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from update_fixtures import answers_as, other_mlp

from sparsepose.codegen import golden
from sparsepose.codegen import image as I
from sparsepose.core.keys import generate, load_private
from sparsepose.core.modelfile import load_model
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host import update as U
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.host.transports import open_transport

pytestmark = [pytest.mark.slow, pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc for the host device")]

E = P.ErrorCode
HEADER = struct.Struct("<4sHHBBH16s16sIHHI32s64s")  # codegen/image.py's table, bytes 0..151


# ---------------------------------------------------------------------------------- fixtures


@dataclass(frozen=True)
class Models:
    factory: golden.IntegerModel  # compiled into the firmware
    other: golden.IntegerModel  # another MLP of the same shape (another training seed)
    nns: golden.IntegerModel  # 64 prototypes: does not fit the MLP firmware's workspace
    key: object  # the Ed25519 private key the firmware knows
    pub: Path  # its public key file
    stranger: object  # another Ed25519 key
    binary: Path  # host device, ASan/UBSan, with the key
    nokey: Path  # host device, ASan/UBSan, without a key
    folder: Path


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> Models:
    import link_fixtures as testing

    folder = testing.shared_folder(tmp_path_factory)
    keys = tmp_path_factory.mktemp("update-keys")
    key, pub = generate(keys / "owner")
    stranger, _ = generate(keys / "stranger")
    factory = testing.tiny_model(folder)
    build = folder / "update-build"
    return Models(
        factory=golden.integer_model(load_model(factory)),
        other=golden.integer_model(load_model(other_mlp(folder))),
        nns=golden.integer_model(load_model(testing.tiny_model(folder, kind="nns"))),
        key=load_private(key),
        pub=pub,
        stranger=load_private(stranger),
        binary=emulator.build_device(factory, "host", build, extra_make=("SANITIZE=1",), pubkey=pub),
        nokey=emulator.build_device(factory, "host", build, extra_make=("SANITIZE=1",)),
        folder=folder,
    )


class HostDevice:
    """The host-port device on a pty with its store in ``flash``; ``restart()`` is a power cycle."""

    def __init__(self, binary: Path, flash: Path, link: str = "serial") -> None:
        self.binary, self.flash, self.link = binary, flash, link
        self.dev: emulator.EmulatedDevice | None = None
        self.client: DeviceClient | None = None
        self.start()

    def start(self) -> DeviceClient:
        proc = subprocess.Popen(
            [str(self.binary), "--link", self.link, "--exit-with-parent", "--pty", "--flash", str(self.flash)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        url = emulator._read_url(proc, 10.0)
        self.dev = emulator.EmulatedDevice(proc, url, "host", self.link)
        self.client = DeviceClient(open_transport(f"can://slcan/{url}" if self.link == "can" else url), timeout=3.0)
        return self.client

    def stop(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.dev is not None:
            self.dev.stop()
            assert self.dev.process.returncode in (0, -15), f"device exited with {self.dev.process.returncode}"
        self.client = self.dev = None

    def restart(self) -> DeviceClient:
        self.stop()
        return self.start()


@pytest.fixture
def host(models: Models, tmp_path: Path) -> Iterator[HostDevice]:
    d = HostDevice(models.binary, tmp_path / "flash.bin")
    try:
        yield d
    finally:
        d.stop()


# ---------------------------------------------------------------------------------- images


def image(im: golden.IntegerModel, key: object | None, **header: object) -> bytes:
    """A model image of ``im`` with header fields replaced (names of codegen/image.py's table),
    signed with ``key`` over the edited header; ``sections`` replaces the payload's sections."""
    secs = header.pop("sections", None) or I.sections(im)
    payload = I.pack_sections(secs)  # type: ignore[arg-type]
    f = dict(
        magic=I.MAGIC,
        version=I.FORMAT_VERSION,
        header_size=I.HEADER_SIZE,
        kind=1 if im.kind == "nns" else 0,
        abi=I.ABI_VERSION,
        flags=I.FLAG_SIGNED if key is not None else 0,
        core=b"any",
        board=b"",
        payload_len=len(payload),
        n_sections=len(secs),  # type: ignore[arg-type]
        n_selftest=I.SELFTEST_VECTORS,
        reserved=0,
        model_hash=bytes.fromhex(im.content_hash),
        sha512=hashlib.sha512(payload).digest(),
    )
    f.update(header)
    signed = HEADER.pack(*(f[k] for k in HEADER_FIELDS))
    sig = key.sign(signed) if key is not None else bytes(64)  # type: ignore[attr-defined]
    return signed + sig + bytes(I.HEADER_SIZE - len(signed) - 64) + payload


HEADER_FIELDS = (
    "magic version header_size kind abi flags core board payload_len n_sections n_selftest reserved model_hash sha512"
).split()


def flip(data: bytes, byte: int, bit: int = 0) -> bytes:
    out = bytearray(data)
    out[byte] ^= 1 << bit
    return bytes(out)


def upload(client: DeviceClient, img: bytes, timeout_s: int = 0, chunk: int = P.MAX_CHUNK, upto: int | None = None):
    """BEGIN, DATA (in ``chunk`` pieces, up to payload byte ``upto``), COMMIT: the slot table."""
    U.begin(client, img[:256], timeout_s)
    payload = img[256:] if upto is None else img[256 : 256 + upto]
    for off in range(0, len(payload), chunk):
        U.send_data(client, off, payload[off : off + chunk])
    return U.commit(client)


def refused(call: Callable[[], object]) -> tuple[str, int, int]:
    with pytest.raises(U.UpdateRefused) as exc:
        call()
    return exc.value.step, exc.value.error.code, exc.value.error.detail


def raw_refused(client: DeviceClient, msg: P.MsgType, payload: bytes) -> tuple[int, int]:
    with pytest.raises(DeviceRejected) as exc:
        client.request(msg, payload, retries=0)
    return exc.value.error.code, exc.value.error.detail


# ---------------------------------------------------------------------------------- the flow


def test_signed_update_trial_confirm_and_restart(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    assert c.hello().model_update
    t = U.slots(c)
    assert (t.active, t.state, t.flags) == (0, 0, P.SLOTS_FLAG_STORE | P.SLOTS_FLAG_KEY)
    assert t.entries[0].model_hash == models.factory.content_hash and t.entries[1].status == 0
    img = image(models.other, models.key)
    t = upload(c, img, chunk=333)  # chunks that are no multiple of the write unit
    assert (t.active, t.state, t.fallback) == (1, 1, 0) and 0 < t.confirm_ms_left <= 30000
    assert t.entries[1].valid and t.entries[1].model_hash == models.other.content_hash
    assert t.entries[1].payload_length == len(img) - 256
    answers_as(c, models.other)
    t = U.confirm(c, models.other.content_hash)
    assert (t.active, t.state, t.fallback, t.confirm_ms_left) == (1, 0, 1, 0)
    c = host.restart()
    t = U.slots(c)
    assert (t.active, t.state, t.boot_count) == (1, 0, 2)
    answers_as(c, models.other)
    # a second update goes into the other slot and falls back to the first
    t = upload(c, image(models.factory, models.key))
    assert (t.active, t.state, t.fallback) == (2, 1, 1)
    answers_as(c, models.factory)
    t = U.slots(c, P.SlotOp.ROLLBACK)
    assert (t.active, t.state) == (1, 0) and t.flags & P.SLOTS_FLAG_ROLLED_BACK and t.entries[2].valid
    answers_as(c, models.other)
    # FACTORY: the compiled-in model, confirmed, also after a restart
    t = U.slots(c, P.SlotOp.FACTORY)
    assert (t.active, t.state, t.fallback) == (0, 0, 0)
    answers_as(c, models.factory)
    c = host.restart()
    assert U.slots(c).active == 0
    answers_as(c, models.factory)


def test_update_over_slcan_isotp(models: Models, tmp_path: Path) -> None:
    d = HostDevice(models.binary, tmp_path / "flash.bin", link="can")
    try:
        assert d.client is not None
        r = U.update(d.client, image(models.other, models.key))
        assert r.slot == "A" and r.confirmed and not r.table.on_trial
        answers_as(d.client, models.other)
    finally:
        d.stop()


def test_an_unconfirmed_trial_falls_back_by_itself(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    t = upload(c, image(models.other, models.key), timeout_s=1)
    assert t.on_trial and 0 < t.confirm_ms_left <= 1000
    time.sleep(1.3)  # no request meanwhile: the device's own clock ends the trial
    t = U.slots(c)
    assert (t.active, t.state, t.confirm_ms_left) == (0, 0, 0) and t.flags & P.SLOTS_FLAG_ROLLED_BACK
    answers_as(c, models.factory)
    assert refused(lambda: U.confirm(c, models.other.content_hash)) == ("MODEL_CONFIRM", E.UPDATE_STATE, 2)
    c = host.restart()
    t = U.slots(c)
    assert t.active == 0 and t.flags & P.SLOTS_FLAG_ROLLED_BACK and t.entries[1].valid
    # the next update goes to the slot without a valid image (B: A holds the rolled-back one), and
    # its confirm clears the flag
    t = U.update(c, image(models.other, models.key)).table
    assert (t.active, t.state) == (2, 0) and not t.flags & P.SLOTS_FLAG_ROLLED_BACK


def test_a_trial_interrupted_by_a_restart_falls_back_at_boot(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    U.update(c, image(models.other, models.key))  # A, confirmed
    t = upload(c, image(models.factory, models.key))  # B on trial, fallback A
    assert (t.active, t.fallback, t.state) == (2, 1, 1)
    c = host.restart()
    t = U.slots(c)
    assert (t.active, t.state, t.fallback) == (1, 0, 1) and t.flags & P.SLOTS_FLAG_ROLLED_BACK
    answers_as(c, models.other)


def test_an_open_upload_does_not_survive_a_reset_or_a_restart(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    img = image(models.other, models.key)
    U.begin(c, img[:256])
    U.send_data(c, 0, img[256:752])
    assert U.slots(c).flags & P.SLOTS_FLAG_UPLOAD
    c.request(P.MsgType.RESET)
    assert refused(lambda: U.commit(c))[1:] == (E.NOT_UPDATING, 0)
    U.begin(c, img[:256])
    U.send_data(c, 0, img[256:752])
    c = host.restart()
    assert refused(lambda: U.send_data(c, 496, img[752:1000]))[1:] == (E.NOT_UPDATING, 0)
    t = U.slots(c)
    assert t.active == 0 and t.entries[1].status == 2 and not t.flags & P.SLOTS_FLAG_UPLOAD
    answers_as(c, models.factory)


def test_repeated_data_is_acknowledged_again_and_not_written(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    img = image(models.other, models.key)
    payload = img[256:]
    U.begin(c, img[:256])
    assert U.send_data(c, 0, payload[:301]).next_offset == 301
    assert U.send_data(c, 0, payload[:301]).next_offset == 301  # the host lost the ACK
    assert U.send_data(c, 100, payload[100:200]).next_offset == 301
    for off in range(301, len(payload), 496):
        U.send_data(c, off, payload[off : off + 496])
    assert U.commit(c).active == 1
    answers_as(c, models.other)


def test_a_power_cut_at_any_flash_operation_of_an_update_leaves_the_old_or_the_new_model(
    models: Models, tmp_path: Path
) -> None:
    """Cut the device (``--cut-after N``) at every flash operation of an update and its confirm, in
    turn, on a store where slot A is active and confirmed. Until CONFIRM's commit unit is written the
    update is not permanent, so a restart after any cut runs A's model (a trial found at boot falls
    back), bit-exact, confirmed; the run without a cut ends with B's. The harness over the host
    tools is the host side's (docs/hub.md); this one checks the engine's own writes: slot erase,
    header, data, magic, and the boot state's erase, record and commit unit."""
    base = tmp_path / "base.bin"
    d = HostDevice(models.binary, base)
    assert d.client is not None
    U.update(d.client, image(models.other, models.key))
    d.stop()
    img = image(models.factory, models.key)
    n = fell_back = 0
    while True:
        n += 1
        flash = tmp_path / f"cut{n}.bin"
        flash.write_bytes(base.read_bytes())
        proc = subprocess.Popen(
            [str(models.binary), "--exit-with-parent", "--pty", "--flash", str(flash), "--cut-after", str(n)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        dev = emulator.EmulatedDevice(proc, emulator._read_url(proc, 10.0), "host", "serial")
        client = DeviceClient(open_transport(dev.url), timeout=0.5, retries=0)
        try:
            U.update(client, img)
            cut = False
        except Exception:  # the link dies with the device
            cut = True
        finally:
            client.close()
            if cut:
                proc.wait(timeout=10)
            dev.stop()
        if cut:
            assert proc.returncode == 3, f"cut {n}: the device exited with {proc.returncode}"
        after = HostDevice(models.binary, flash)
        try:
            c = after.client
            assert c is not None
            want = models.other if cut else models.factory
            answers_as(c, want)
            t = U.slots(c)
            assert (t.active, t.state) == ((1, 0) if cut else (2, 0)), f"cut {n}: {t}"
            fell_back += bool(t.flags & P.SLOTS_FLAG_ROLLED_BACK)
        finally:
            after.stop()
        if not cut:
            break
    assert n > 10 and fell_back >= 3, (n, fell_back)  # cuts after COMMIT's record: boot fell back


# ---------------------------------------------------------------------------------- refusals


def _selftest_broken(m: Models) -> bytes:
    secs = I.sections(m.other)
    last = secs[-1]
    assert last.tag == I.T_SELFTEST_OUT
    bad = bytearray(last.data)
    bad[2 * 4 * 5] ^= 1  # vector 0, segment 5, w
    return image(m.other, m.key, sections=[*secs[:-1], I.Section(last.tag, last.half, bytes(bad))])


def _sections_broken(m: Models) -> bytes:
    secs = I.sections(m.other)
    assert secs[2].tag == I.T_WORKSPACE
    secs[2] = I.Section(I.T_WORKSPACE, secs[2].half, secs[2].data[:8])  # too short
    return image(m.other, m.key, sections=secs)


# name: (the image, the refusing step, code, detail); None detail: any
CASES: dict[str, tuple[Callable[[Models], bytes], str, int, int | None]] = {
    "unsigned": (lambda m: image(m.other, None), "MODEL_BEGIN", E.IMAGE_UNSIGNED, 0),
    "wrong key": (lambda m: image(m.other, m.stranger), "MODEL_COMMIT", E.IMAGE_SIGNATURE, 1),
    "zero signature, signed flag": (
        lambda m: image(m.other, m.key)[:152] + bytes(64) + image(m.other, m.key)[216:],
        "MODEL_COMMIT",
        E.IMAGE_UNSIGNED,
        0,
    ),
    "header bit flip (model hash)": (
        lambda m: flip(image(m.other, m.key), 60, 3),
        "MODEL_COMMIT",
        E.IMAGE_SIGNATURE,
        1,
    ),
    "header bit flip (payload digest)": (
        lambda m: flip(image(m.other, m.key), 100),
        "MODEL_COMMIT",
        E.IMAGE_HASH,
        0,
    ),
    "header bit flip (kind)": (lambda m: flip(image(m.other, m.key), 8, 2), "MODEL_BEGIN", E.IMAGE_KIND, 4),
    "payload bit flip": (lambda m: flip(image(m.other, m.key), 256 + 1000, 5), "MODEL_COMMIT", E.IMAGE_HASH, 0),
    "signature bit flip": (lambda m: flip(image(m.other, m.key), 152 + 17, 1), "MODEL_COMMIT", E.IMAGE_SIGNATURE, 1),
    "bad magic": (lambda m: image(m.other, m.key, magic=b"SPMX"), "MODEL_BEGIN", E.IMAGE_HEADER, 1),
    "format version 2": (lambda m: image(m.other, m.key, version=2), "MODEL_BEGIN", E.IMAGE_VERSION, 1),
    "another kind": (lambda m: image(m.other, m.key, kind=7), "MODEL_BEGIN", E.IMAGE_KIND, 7),
    "another ABI": (lambda m: image(m.other, m.key, abi=2), "MODEL_BEGIN", E.IMAGE_ABI, 1),
    "another core": (lambda m: image(m.other, m.key, core=b"cortex-m4"), "MODEL_BEGIN", E.IMAGE_TARGET, 1),
    "another board": (lambda m: image(m.other, m.key, board=b"mps2-an386"), "MODEL_BEGIN", E.IMAGE_TARGET, 2),
    "too big for a slot": (lambda m: image(m.other, m.key, payload_len=300_000), "MODEL_BEGIN", E.IMAGE_TOO_BIG, 1),
    "too big for the workspace": (lambda m: image(m.nns, m.key), "MODEL_COMMIT", E.IMAGE_TOO_BIG, 2),
    "malformed section": (_sections_broken, "MODEL_COMMIT", E.IMAGE_SECTIONS, None),
    "self-test mismatch": (_selftest_broken, "MODEL_COMMIT", E.IMAGE_SELFTEST, 0),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_image_is_refused_and_the_old_model_answers(models: Models, host: HostDevice, case: str) -> None:
    c = host.client
    assert c is not None
    make, step, code, detail = CASES[case]
    got = refused(lambda: upload(c, make(models)))
    assert got[:2] == (step, code) and (detail is None or got[2] == detail), got
    t = U.slots(c)
    assert (t.active, t.state) == (0, 0) and not t.flags & P.SLOTS_FLAG_UPLOAD and not t.entries[1].valid
    answers_as(c, models.factory)
    assert refused(lambda: U.commit(c))[1] == E.NOT_UPDATING  # the refusal abandoned the upload
    # the device takes a good image after it
    assert upload(c, image(models.other, models.key)).active == 1


def test_transfer_and_state_refusals(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    img = image(models.other, models.key)
    payload = img[256:]
    assert refused(lambda: U.send_data(c, 0, payload[:10]))[1:] == (E.NOT_UPDATING, 0)
    assert refused(lambda: U.commit(c))[1:] == (E.NOT_UPDATING, 0)
    # truncated upload + COMMIT
    assert refused(lambda: upload(c, img, upto=1000))[1:] == (E.IMAGE_INCOMPLETE, len(payload) - 1000)
    # a gap, and data past the payload
    U.begin(c, img[:256])
    U.send_data(c, 0, payload[:496])
    assert refused(lambda: U.send_data(c, 600, payload[600:700]))[1:] == (E.UPDATE_OFFSET, 0)
    assert refused(lambda: U.commit(c))[1] == E.NOT_UPDATING
    U.begin(c, img[:256])
    for off in range(0, len(payload) - 100, 496):
        U.send_data(c, off, payload[off : min(off + 496, len(payload) - 100)])
    assert refused(lambda: U.send_data(c, len(payload) - 100, payload[-100:] + b"\0"))[1] == E.UPDATE_OFFSET
    # CONFIRM / ROLLBACK without a trial, then BEGIN during a trial and CONFIRM with another hash
    assert refused(lambda: U.confirm(c, models.other.content_hash))[1:] == (E.UPDATE_STATE, 2)
    assert refused(lambda: U.slots(c, P.SlotOp.ROLLBACK))[1:] == (E.UPDATE_STATE, 4)
    upload(c, img)
    assert refused(lambda: U.begin(c, img[:256]))[1:] == (E.UPDATE_STATE, 1)
    assert refused(lambda: U.confirm(c, models.factory.content_hash))[1:] == (E.UPDATE_STATE, 3)
    answers_as(c, models.other)
    # during a stream every MODEL_* request is refused, the query too
    c.stream_start(30)
    assert refused(lambda: U.slots(c))[1:] == (E.UPDATE_STATE, 5)
    assert refused(lambda: U.confirm(c, models.other.content_hash))[1:] == (E.UPDATE_STATE, 5)
    c.stream_stop()
    assert U.confirm(c, models.other.content_hash).state == 0


def test_message_sizes_ops_and_reserved_fields(models: Models, host: HostDevice) -> None:
    c = host.client
    assert c is not None
    hdr = image(models.other, models.key)[:256]
    assert raw_refused(c, P.MsgType.MODEL_BEGIN, bytes(4) + hdr[:255]) == (E.BAD_LENGTH, 260)
    assert raw_refused(c, P.MsgType.MODEL_DATA, bytes(4)) == (E.BAD_LENGTH, 5)
    assert raw_refused(c, P.MsgType.MODEL_DATA, bytes(501)) == (E.BAD_LENGTH, 500)
    assert raw_refused(c, P.MsgType.MODEL_COMMIT, b"\0") == (E.BAD_LENGTH, 0)
    assert raw_refused(c, P.MsgType.MODEL_CONFIRM, bytes(31)) == (E.BAD_LENGTH, 32)
    assert raw_refused(c, P.MsgType.MODEL_SLOTS, bytes(3)) == (E.BAD_LENGTH, 4)
    assert raw_refused(c, P.MsgType.MODEL_SLOTS, bytes([3, 0, 0, 0])) == (E.BAD_INPUT, 101)
    assert raw_refused(c, P.MsgType.MODEL_SLOTS, bytes([0, 1, 0, 0])) == (E.BAD_INPUT, 102)
    assert raw_refused(c, P.MsgType.MODEL_BEGIN, struct.pack("<HH", 0, 1) + hdr) == (E.BAD_INPUT, 102)
    answers_as(c, models.factory)


def test_without_a_key_every_commit_is_refused(models: Models, tmp_path: Path) -> None:
    d = HostDevice(models.nokey, tmp_path / "flash.bin")
    try:
        c = d.client
        assert c is not None
        assert not U.slots(c).flags & P.SLOTS_FLAG_KEY
        assert refused(lambda: upload(c, image(models.other, models.key))) == (
            "MODEL_COMMIT",
            E.IMAGE_SIGNATURE,
            2,
        )
        answers_as(c, models.factory)
    finally:
        d.stop()


def test_a_device_without_the_update_part_answers_no_store(models: Models) -> None:
    """The in-process device links no update part (sp_update_none.c): factory model only."""
    import link_fixtures as testing

    from sparsepose.host.transports.inproc import InprocDevice, InprocTransport

    model = testing.tiny_model(models.folder)
    library = testing.inproc_library(model, models.folder)
    c = DeviceClient(InprocTransport(InprocDevice(library), url=f"inproc://{model}"), timeout=2.0)
    try:
        assert not c.hello().model_update
        t = U.slots(c)
        assert (t.active, t.flags) == (0, 0) and t.entries[0].model_hash == models.factory.content_hash
        assert refused(lambda: U.begin(c, image(models.other, models.key)[:256]))[1:] == (E.NO_STORE, 0)
        assert refused(lambda: U.slots(c, P.SlotOp.FACTORY))[1:] == (E.NO_STORE, 0)
    finally:
        c.close()


# ---------------------------------------------------------------------------------- Cortex-M4


@pytest.mark.skipif(shutil.which("qemu-system-arm") is None, reason="needs qemu-system-arm")
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="needs arm-none-eabi-gcc")
def test_signed_update_on_the_cortex_m4_under_qemu(models: Models) -> None:
    import link_fixtures as testing

    factory = testing.tiny_model(models.folder)
    binary = emulator.build_device(factory, "mps2-an386", models.folder / "update-build", pubkey=models.pub)
    with emulator.start_device(binary, "mps2-an386") as dev:
        c = DeviceClient(open_transport(dev.url), timeout=3.0)
        try:
            assert c.hello().model_update
            img = image(models.other, models.key, core=b"cortex-m4", board=b"mps2-an386")
            assert refused(lambda: upload(c, image(models.other, models.stranger)))[1:] == (E.IMAGE_SIGNATURE, 1)
            t = upload(c, img)
            assert (t.active, t.state, t.fallback) == (1, 1, 0)
            answers_as(c, models.other)
            t = U.confirm(c, models.other.content_hash)
            assert (t.active, t.state) == (1, 0)
            answers_as(c, models.other)
        finally:
            c.close()
