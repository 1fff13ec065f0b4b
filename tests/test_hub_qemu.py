"""The hub on the Cortex-M4 board under qemu (mps2-an386), and the raw-CAN calibration flow.

* calibrate → verify from raw sensor readings, bit-exact, through the CLI, on the qemu board;
* a reboot (``system_reset`` on qemu's monitor: RAM, and so the board's flash store in PSRAM at
  0x21000000, ``ports/cortex-m/flash_ram.c``, is kept) keeps a confirmed update and the calibration,
  and a model left on trial falls back at that reboot;
* the store saved with ``pmemsave`` and put back into a NEW qemu by its generic loader
  (``-device loader,...,force-raw=on``): the model and the calibration survive a qemu run;
* raw-CAN calibration (docs/protocol.md 3.11, "Raw-CAN flow") on the host device over SLCAN:
  BEGIN with flag bit 0 over ISO-TP, the window as raw sets, CALIBRATED with the BEGIN's seq, and
  the following raw pose frames bit-exact with ``codegen/golden_calib.py``.

The devices are the real firmware (the tiny model of ``tests/link_fixtures.py``) built with a
public key of the test's own; the golden models are ``codegen/golden.py`` and ``golden_calib.py``.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from update_fixtures import answers_as, other_mlp

from sparsepose.codegen import golden
from sparsepose.codegen import golden_calib as gc
from sparsepose.codegen import image as I
from sparsepose.core import quaternion as qt
from sparsepose.core import sensors as S
from sparsepose.core.errors import SparseposeError
from sparsepose.core.keys import generate, load_private
from sparsepose.core.modelfile import load_model
from sparsepose.host import calibrate as C
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host import update as U
from sparsepose.host.calibrate_can import calibrate_raw_can
from sparsepose.host.client import DeviceClient, DeviceRejected
from sparsepose.host.transports import open_transport

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = [pytest.mark.slow, pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")]
HAVE_QEMU = shutil.which("qemu-system-arm") is not None and shutil.which("arm-none-eabi-gcc") is not None
needs_qemu = pytest.mark.skipif(not HAVE_QEMU, reason="needs qemu-system-arm and arm-none-eabi-gcc")

BOARD = "mps2-an386"
STORE_BASE = 0x21000000
#: ports/cortex-m/flash_ram.c: the format-mark page, slots A and B of 256 KB, boot state and calibration 2 pages each
STORE_BYTES = 4096 + 2 * 256 * 1024 + 4 * 4096
LIMIT = gc.motion_q14_of_deg(C.DEFAULT_STILL_DEG)
NPOSE_FRAMES, VERIFY_FRAMES = 24, 20  # small for CI time


@dataclass(frozen=True)
class Hub:
    model: Path
    data: Path
    factory: golden.IntegerModel
    other: golden.IntegerModel  # the same shape, another training seed: another hash
    key: object
    elf: Path  # mps2-an386 with the public key built in
    folder: Path


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Hub:
    import link_fixtures as testing

    folder = testing.shared_folder(tmp_path_factory)
    model = testing.tiny_model(folder)
    key, pub = generate(tmp_path_factory.mktemp("hub-keys") / "owner")
    elf = Path()
    if HAVE_QEMU:
        elf = emulator.build_device(model, BOARD, folder / "build", pubkey=pub)
    return Hub(
        model=model,
        data=testing.tiny_dataset(folder),
        factory=golden.integer_model(load_model(model)),
        other=golden.integer_model(load_model(other_mlp(folder))),
        key=load_private(key),
        elf=elf,
        folder=folder,
    )


class Monitor:
    """qemu's human monitor on a unix socket: one command at a time, its output back."""

    def __init__(self, path: Path, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                self.sock.connect(str(path))
                break
            except OSError:
                self.sock.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.sock.settimeout(timeout)
        self._until_prompt()

    def _until_prompt(self) -> str:
        buf = b""
        while not buf.endswith(b"(qemu) "):
            chunk = self.sock.recv(4096)
            if not chunk:
                raise SparseposeError(f"qemu's monitor closed: {buf[-300:]!r}")
            buf += chunk
        return buf.decode(errors="replace")

    def command(self, line: str) -> str:
        self.sock.sendall(line.encode() + b"\n")
        return self._until_prompt()

    def close(self) -> None:
        self.sock.close()


class QemuHub:
    """The mps2-an386 device under qemu with its monitor; ``reboot()`` is ``system_reset``."""

    def __init__(self, elf: Path, store: Path | None = None) -> None:
        self._dir = Path(tempfile.mkdtemp(prefix="sp-mon-"))  # a unix socket path must stay short
        sock = self._dir / "monitor"
        extra = ("-device", f"loader,file={store},addr=0x{STORE_BASE:08x},force-raw=on") if store else ()
        self.dev = emulator.start_device(elf, BOARD, monitor=f"unix:{sock},server=on,wait=off", qemu_extra=extra)
        try:
            self.monitor = Monitor(sock)
            self.client = DeviceClient(open_transport(self.dev.url), timeout=3.0)
        except BaseException:
            self.dev.stop()
            shutil.rmtree(self._dir, ignore_errors=True)
            raise

    def reconnect(self) -> DeviceClient:
        """A new client (qemu's UART socket takes one at a time: close it to let a CLI run connect)."""
        self.client.close()
        self.client = DeviceClient(open_transport(self.dev.url), timeout=3.0)
        return self.client

    def reboot(self) -> DeviceClient:
        self.client.close()
        self.monitor.command("system_reset")
        time.sleep(emulator.BOOT_S)
        return self.reconnect()

    def save_store(self, path: Path) -> None:
        out = self.monitor.command(f'pmemsave 0x{STORE_BASE:08x} {STORE_BYTES} "{path}"')  # quoted: / is division
        assert path.exists() and path.stat().st_size == STORE_BYTES, out[-300:]

    def stop(self) -> None:
        self.client.close()
        self.monitor.close()
        self.dev.stop()
        shutil.rmtree(self._dir, ignore_errors=True)


@pytest.fixture
def qemu_hub(hub: Hub) -> Iterator[QemuHub]:
    q = QemuHub(hub.elf)
    try:
        yield q
    finally:
        q.stop()


def _cli(*args: str) -> dict:
    res = subprocess.run([sys.executable, "-m", "sparsepose.cli", *args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:] + res.stdout[-3000:]
    return json.loads(res.stdout)


def _cli_mounts(hub: Hub, seed: int) -> np.ndarray:
    """What ``device calibrate --data toy --npose-frames 24 --seed S`` sends, simulated again here:
    the mounts golden_calibrate gives for it."""
    from sparsepose.core.dataset import load

    segs = [int(s) for s in hub.factory.sensor_segments]  # segment indices
    window = C.npose_window(load(hub.data), 0, NPOSE_FRAMES)[:, segs]
    raw = C.raw_inputs(np.zeros((0, len(segs), 4)), window, S.PAPER_MEASURED_NOISE, seed)
    return gc.golden_calibrate(raw.window_q14, LIMIT).mounts


def _image(hub: Hub, im: golden.IntegerModel) -> bytes:
    return I.build_image(im, core="cortex-m4", board=BOARD, private_key=hub.key)


# ---------------------------------------------------------------------------------- qemu board


@needs_qemu
def test_calibrate_then_verify_raw_sensors_bit_exact_and_a_reboot_keeps_it(hub: Hub, qemu_hub: QemuHub) -> None:
    url = qemu_hub.dev.url
    qemu_hub.client.close()  # the CLI runs connect to qemu's one-client UART socket
    common = ["--data", str(hub.data), "--npose-frames", str(NPOSE_FRAMES), "--seed", "3"]
    st = _cli("device", "calibrate", url, *common, "--json", "--timeout", "3")
    assert st["state"] == "calibrated" and st["persistent"] and st["store"] and st["frames"] == NPOSE_FRAMES
    np.testing.assert_array_equal(np.array(st["mounts_q14"]), _cli_mounts(hub, 3))

    out = _cli(
        "verify", url, "--model", str(hub.model), *common, "--raw-sensors", "--frames", str(VERIFY_FRAMES),
        "--json", "--timeout", "3",
    )  # fmt: skip
    assert out["passed"] and out["bit_exact"] and out["frames"] == VERIFY_FRAMES, out.get("failures")
    assert out["device"]["build_target"] == BOARD

    c = qemu_hub.reconnect()
    before = C.query(c)
    c = qemu_hub.reboot()
    after = C.query(c)
    assert after.calibrated and after.persistent and after.seq == before.seq
    np.testing.assert_array_equal(after.mounts, before.mounts)
    answers_as(c, hub.factory, after.mounts)  # raw readings through the stored mounts, bit-exact


@needs_qemu
def test_a_reboot_keeps_a_confirmed_update_and_a_trial_falls_back(hub: Hub, qemu_hub: QemuHub, tmp_path: Path) -> None:
    c = qemu_hub.client
    res = U.update(c, _image(hub, hub.other))  # signed update + CONFIRM
    assert res.confirmed and res.table.state == 0
    slot, writes = res.table.active, res.table.boot_count  # the boot-state record's seq
    frames_before = c.stats()["frames_ok"]

    c = qemu_hub.reboot()
    assert c.stats()["frames_ok"] < min(frames_before, 3), "system_reset did not reboot the device"
    t = U.slots(c)
    assert t.boot_count == writes  # a confirmed model boots without a boot-state write
    assert (t.active, t.state) == (slot, 0) and t.entries[slot].model_hash == hub.other.content_hash
    answers_as(c, hub.other)

    trial = U.update(c, _image(hub, hub.factory), confirm=False, confirm_timeout_s=600)
    assert trial.table.on_trial and trial.table.active != slot and trial.table.fallback == slot
    assert c.hello().model_hash == hub.factory.content_hash
    c = qemu_hub.reboot()  # a reboot during the trial: back to the model before it
    t = U.slots(c)
    assert t.boot_count == trial.table.boot_count + 1  # the fallback, written at boot
    assert (t.active, t.state) == (slot, 0) and t.flags & P.SLOTS_FLAG_ROLLED_BACK
    answers_as(c, hub.other)

    # persistence across qemu runs: the store saved from this qemu, loaded into a new one
    store = tmp_path / "store.bin"
    qemu_hub.save_store(store)
    st = C.calibrate(c, C.raw_inputs(np.zeros((0, 5, 4)), np.tile(qt.IDENTITY, (12, 5, 1)),
                                     S.PAPER_MEASURED_NOISE, 4).window_q14, LIMIT)  # fmt: skip
    qemu_hub.save_store(store)  # now with the calibration too
    qemu_hub.stop()
    fresh = QemuHub(hub.elf, store)
    try:
        t = U.slots(fresh.client)
        assert (t.active, t.state) == (slot, 0) and t.entries[slot].model_hash == hub.other.content_hash
        back = C.query(fresh.client)
        assert back.calibrated and back.seq == st.seq
        np.testing.assert_array_equal(back.mounts, st.mounts)
        answers_as(fresh.client, hub.other, st.mounts)
    finally:
        fresh.stop()
    # and without the loader image a new qemu starts with an empty store: the factory model
    empty = QemuHub(hub.elf)
    try:
        assert U.slots(empty.client).active == 0 and not C.query(empty.client).calibrated
    finally:
        empty.stop()


# ---------------------------------------------------------------------------------- raw-CAN flow


def test_raw_can_calibration_flow_over_slcan(hub: Hub, tmp_path: Path) -> None:
    import link_fixtures as testing

    from sparsepose.host.stream import RawCanFrames

    binary = testing.built_device(hub.model, "host", hub.folder)
    proc = subprocess.Popen(
        [str(binary), "--link", "can", "--exit-with-parent", "--pty", "--flash", str(tmp_path / "flash.bin")],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    dev = emulator.EmulatedDevice(proc, emulator._read_url(proc, 10.0), "host", "can")
    client = DeviceClient(open_transport(f"can://slcan/{dev.url}"), timeout=3.0)
    try:
        im = hub.factory
        n = len(im.sensor_segments)
        segs = qt.normalize(np.random.default_rng(11).normal(size=(6, n, 4)))
        raw = C.raw_inputs(segs, np.tile(qt.IDENTITY, (NPOSE_FRAMES, n, 1)), S.PAPER_MEASURED_NOISE, 12)
        for raw_stream in (None, False):  # BAD_INPUT 104: without a stream, and during a non-raw one
            if raw_stream is not None:
                client.stream_start(50, raw_can=raw_stream)
            with pytest.raises(DeviceRejected) as exc:
                client.request(P.MsgType.CALIBRATE, C.pack_begin(4, LIMIT, raw_can=True))
            assert (exc.value.error.code, exc.value.error.detail) == (P.ErrorCode.BAD_INPUT, 104)
        client.stream_stop()
        with pytest.raises(SparseposeError, match="raw-CAN stream"):
            calibrate_raw_can(client, raw.window_q14, LIMIT)
        client.stream_start(50, raw_can=True)
        frames = RawCanFrames(client.transport)
        # before: the raw readings go to the learner as they are (not calibrated)
        for i in range(2):
            frames.send(i, raw.readings_q14[i])
        got = _collect(frames, 2)
        uncal = golden.infer(im, raw.readings_q14[:2].astype(np.int64))
        for i in range(2):
            np.testing.assert_array_equal(got[i], uncal[i])

        st = calibrate_raw_can(client, raw.window_q14, LIMIT, sent=frames._sent)
        assert st.calibrated and st.persistent and st.frames == NPOSE_FRAMES and not st.raw_can
        np.testing.assert_array_equal(st.mounts, gc.golden_calibrate(raw.window_q14, LIMIT).mounts)
        assert frames.poll(0.2) == []  # the window's sets got no pose frames

        # after: the same stream, the new mounts applied, bit-exact with the golden calibrated model
        for i in range(len(segs)):
            frames.send(100 + i, raw.readings_q14[i])
        got = _collect(frames, len(segs))
        want = gc.infer_raw(im, st.mounts, raw.readings_q14)
        assert sorted(got) == [100 + i for i in range(len(segs))]
        for i in range(len(segs)):
            np.testing.assert_array_equal(got[100 + i], want[i])
        stats = client.stream_stop()
        assert stats["received"] == 2 + NPOSE_FRAMES + len(segs)

        # a window that moves is refused, over ISO-TP with the BEGIN's seq; the calibration stays
        client.stream_start(50, raw_can=True)
        turn = qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.deg2rad(np.linspace(0, 50, NPOSE_FRAMES)))
        moved = C._q14(qt.multiply(turn[:, None, :], raw.window_q14 / 16384.0))
        with pytest.raises(SparseposeError, match=r"moved 5\d\.\d deg"):
            calibrate_raw_can(client, moved, LIMIT)
        client.stream_stop()
        np.testing.assert_array_equal(C.query(client).mounts, st.mounts)

        # the same flow from the command line: device calibrate --raw-can
        client.close()
        args = ["--data", str(hub.data), "--npose-frames", str(NPOSE_FRAMES), "--seed", "5", "--raw-can"]
        out = _cli("device", "calibrate", f"can://slcan/{dev.url}", *args, "--json", "--timeout", "3")
        assert out["state"] == "calibrated" and not out["raw_can"] and out["record_seq"] == st.seq + 1
        np.testing.assert_array_equal(np.array(out["mounts_q14"]), _cli_mounts(hub, 5))
    finally:
        client.close()
        dev.stop()


def _collect(frames, count: int, timeout: float = 5.0) -> dict[int, np.ndarray]:
    got: dict[int, np.ndarray] = {}
    deadline = time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        for r in frames.poll(0.2):
            assert r.error is None, f"frame {r.index}: raw-CAN error {r.error}"
            got[r.index] = r.pose
    assert len(got) == count, f"{len(got)} of {count} raw-CAN answers"
    return got
