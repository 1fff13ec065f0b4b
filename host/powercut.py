"""The power-cut harness: cut power at every flash operation of an update, a confirm, a rollback, a
FACTORY switch and a calibration store, in turn, and check what the device boots into.

The device is the host build with its flash store in a file (``--flash FILE``); ``--cut-after N``
makes its N-th flash operation tear (a write stores half, an erase clears half) and the process exit
with status 3, as a power loss would (``firmware/ports/host/flash_file.c``). For each scenario:

1. ``prepare`` runs once on an erased store, without a cut; the store file is then the scenario's
   starting state (a snapshot);
2. for N = ``first``, ``first`` + 1, ...: the snapshot is restored, the device starts with
   ``--cut-after N`` and runs ``lead`` (requests whose flash operations are not this scenario's:
   ``first`` is one more than their count, found by bisection) and then ``action``, until the
   power cut ends it;
3. the device restarts on the same file, without a cut, and :func:`check` asks it: it boots and
   answers HELLO; INFO's model hash is the old or the new one (never a mix, never none); INFER
   gives that model's golden pose bit for bit; the slot table is consistent with INFO (the active
   entry valid with INFO's hash, no trial, no open upload, fallback = active when confirmed, no
   valid slot with an unknown model); the calibration is the old or the new one. An action that
   was answered to its end must have left the new state (a reply means the state is durable);
4. the loop ends with the first N at which the action ran to its end with no cut (N − ``first``
   cut points: every flash operation of the scenario).

:func:`run_scenario` returns a :class:`Report` (cut points, outcomes, failures); tests and benches
share it (tests/test_update_powercut.py).
"""

from __future__ import annotations

import subprocess
import termios
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sparsepose.codegen import golden
from sparsepose.codegen import golden_calib as gc
from sparsepose.core.errors import SparseposeError

from . import calibrate as C
from . import emulator
from . import protocol as P
from . import update as U
from .client import DeviceClient
from .transports import open_transport

#: the exit status of a host device whose power was cut (flash_file.c)
CUT_STATUS = 3
#: what a request to a device that lost power raises: no reply, a closed pty, a dead socket
DIED = (SparseposeError, OSError, termios.error)

Step = Callable[[DeviceClient], object]


@dataclass(frozen=True)
class Known:
    """What the device may legitimately carry: models by hash, calibrations (mounts) by name."""

    models: dict[str, golden.IntegerModel]
    inputs: np.ndarray  # (n, n_sensors, 4) int16 Q14 test inputs for INFER


@dataclass
class Scenario:
    """One operation to cut: its starting state, the steps before it, itself, the two outcomes."""

    name: str
    action: Step
    old_model: str
    new_model: str
    prepare: Step | None = None
    lead: Step | None = None
    old_mounts: np.ndarray | None = None  # None: not calibrated
    new_mounts: np.ndarray | None = None
    #: prepare leaves state that a clean stop would change (a trial): snapshot the file while it runs
    snapshot_running: bool = False


@dataclass
class Report:
    """One scenario's cut points (``cuts``), outcomes and failures (each a line naming N)."""

    scenario: str
    first: int = 1
    cuts: int = 0
    outcomes: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    finished_at: int = 0  # the N at which the action ran to its end (its flash operations: N - 1)
    stride: int = 1  # > 1: a sample; the operation count is then only bounded by finished_at - 1

    def to_json(self) -> dict:
        return {
            "scenario": self.scenario,
            "first_cut": self.first,
            "stride": self.stride,
            "cut_points": self.cuts,
            "flash_operations": self.finished_at - 1 if self.stride == 1 else None,
            "outcomes": dict(self.outcomes),
            "failures": list(self.failures),
        }


class HostDevice:
    """The host-build device on one flash file: start it (optionally with a power cut), stop it."""

    def __init__(self, binary: str | Path, flash: str | Path, timeout: float = 2.0) -> None:
        self.binary = Path(binary)
        self.flash = Path(flash)
        self.timeout = timeout
        self.last_exit: int | None = None  # exit status of a device that died before it reported its link
        self.last_error: str = ""  # what the last run's steps raised

    def start(self, cut: int | None = None) -> tuple[emulator.EmulatedDevice, DeviceClient]:
        argv = [str(self.binary), "--link", "serial", "--exit-with-parent", "--pty", "--flash", str(self.flash)]
        if cut is not None:
            argv += ["--cut-after", str(cut)]
        proc = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
        try:
            dev = emulator.EmulatedDevice(proc, emulator._read_url(proc, 10.0), "host", "serial")
        except BaseException:
            if proc.poll() is None:
                proc.kill()
            self.last_exit = proc.wait()
            if proc.stderr is not None:
                proc.stderr.close()
            raise
        try:
            # the pty exists once the link is reported: failing to open it means the device died
            link = open_transport(dev.url, open_timeout=0.2)
            client = DeviceClient(link, timeout=self.timeout, retries=0 if cut else 1)
        except BaseException:
            dev.stop()  # e.g. cut during boot after it reported its link: the pty is gone
            self.last_exit = dev.process.returncode
            raise
        return dev, client

    def run(self, *steps: Step | None, cut: int | None = None) -> tuple[bool, bool]:
        """Start (with ``cut``), run the steps, then a HELLO (it flushes a cut that follows the last
        reply); (whether every step was answered, whether the power was cut)."""
        answered = False
        dev = None
        client = None
        self.last_exit = None
        self.last_error = ""
        try:
            dev, client = self.start(cut)
            for step in steps:
                if step is not None:
                    step(client)
            answered = True
            client.hello()
        except DIED as exc:
            self.last_error = str(exc)
        finally:
            if client is not None:
                client.close()
            if dev is not None:
                dev.stop()  # a device that was cut is exiting (its link closed first): wait for its status
                code = dev.process.returncode
            else:
                code = self.last_exit  # it died before it reported its link: a cut during boot
        return answered, code == CUT_STATUS

    def snapshot(self, prepare: Step | None, running: bool = False) -> bytes:
        """Run ``prepare`` on an erased store and return the store file's bytes (``running``: read
        while the device still runs, as a power loss right after it would leave them)."""
        self.flash.write_bytes(b"")
        if prepare is None:
            return self.flash.read_bytes()
        dev, client = self.start()
        try:
            prepare(client)
            client.hello()
            if running:
                return self.flash.read_bytes()
        finally:
            client.close()
            dev.stop()
        return self.flash.read_bytes()


def first_cut(dev: HostDevice, base: bytes, lead: Step | None) -> int:
    """One more than the flash operations of ``lead`` (device start included): the smallest N at
    which ``lead`` runs to its end with ``--cut-after N``, by doubling and bisection."""
    if lead is None:
        return 1

    def survives(n: int) -> bool:
        dev.flash.write_bytes(base)
        answered, cut = dev.run(lead, cut=n)
        return answered and not cut

    hi = 1
    while not survives(hi):
        hi *= 2
        if hi > 1 << 20:
            raise SparseposeError("the lead steps of a power-cut scenario never finish")
    lo = hi // 2  # survives(lo) is False (or lo = 0)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if survives(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _expected_pose(im: golden.IntegerModel, inputs: np.ndarray, cal: C.CalibrationState) -> np.ndarray:
    if cal.calibrated:
        return gc.infer_raw(im, cal.mounts, inputs)
    return golden.infer(im, inputs.astype(np.int64))


def check(client: DeviceClient, known: Known, sc: Scenario) -> tuple[str, list[str]]:
    """Ask the restarted device what it runs; (``"old"``/``"new"`` plus the calibration's, problems)."""
    bad: list[str] = []
    info = client.hello()
    allowed = {sc.old_model: "old", sc.new_model: "new"}
    if info.model_hash not in allowed:
        known_name = "a known model" if info.model_hash in known.models else "no model it was given"
        return "?", [f"INFO names model {info.model_hash[:16]}, neither the old nor the new one ({known_name})"]
    which = allowed[info.model_hash] if sc.old_model != sc.new_model else "same"
    cal = C.query(client)
    mounts_ok = {"old": sc.old_mounts, "new": sc.new_mounts}
    cal_which = "?"
    for name, want in mounts_ok.items():
        if (want is None and not cal.calibrated) or (
            want is not None and cal.calibrated and np.array_equal(cal.mounts, want)
        ):
            cal_which = name
            break
    if cal_which == "?":
        bad.append(f"the calibration is neither the old nor the new one ({cal.state}, mounts {cal.mounts.tolist()})")
    im = known.models[info.model_hash]
    want_pose = _expected_pose(im, known.inputs, cal)
    for i, q in enumerate(known.inputs):
        got = client.infer(q).pose
        if not np.array_equal(got, want_pose[i]):
            bad.append(f"INFER {i} differs from the golden pose of model {info.model_hash[:16]}")
            break
    if info.model_update:
        table = U.slots(client)
        entry = table.active_entry
        if table.on_trial:
            bad.append("a trial survived the restart (a trial at boot falls back)")
        if table.flags & P.SLOTS_FLAG_UPLOAD:
            bad.append("an upload is open after the restart")
        if not table.on_trial and table.fallback != table.active:
            bad.append(f"confirmed, but the fallback {table.fallback} is not the active model {table.active}")
        if not entry.valid or entry.model_hash != info.model_hash:
            bad.append(
                f"the slot table's active {P.SLOT_NAMES.get(table.active)} is {entry.to_json()['status']} "
                f"{entry.model_hash[:16]}, INFO says {info.model_hash[:16]}"
            )
        for i, e in enumerate(table.entries):
            if e.valid and e.model_hash not in known.models:
                bad.append(f"slot {P.SLOT_NAMES[i]} holds a valid image of an unknown model {e.model_hash[:16]}")
    return f"{which}/{cal_which}", bad


def run_scenario(dev: HostDevice, known: Known, sc: Scenario, stride: int = 1, max_ops: int = 100_000) -> Report:
    """Cut ``sc`` at each of its flash operations in turn (``stride`` > 1: every stride-th, a quick
    sample that still runs to the scenario's end); see the module docstring."""
    base = dev.snapshot(sc.prepare, sc.snapshot_running)
    rep = Report(sc.name, first=first_cut(dev, base, sc.lead), stride=stride)
    n = rep.first
    while n < rep.first + max_ops:
        dev.flash.write_bytes(base)
        answered, was_cut = dev.run(sc.lead, sc.action, cut=n)
        try:
            d, client = dev.start()
        except SparseposeError as exc:
            rep.failures.append(f"{sc.name}, cut at flash operation {n}: the device does not boot: {exc}")
            break
        try:
            outcome, bad = check(client, known, sc)
        except DIED as exc:
            outcome, bad = "?", [f"the restarted device does not answer: {exc}"]
        finally:
            client.close()
            d.stop()
        if answered and not outcome.startswith(("new", "same")):
            bad.append("the action was answered to its end, but the device came back with the old state")
        if answered and sc.new_mounts is not None and not outcome.endswith("/new"):
            bad.append("the calibration store was answered, but the device came back with the old calibration")
        rep.failures += [f"{sc.name}, cut at flash operation {n}: {b}" for b in bad]
        if not was_cut:
            rep.finished_at = n
            if not answered:
                rep.failures.append(f"{sc.name}: the action failed without a power cut at N = {n}: {dev.last_error}")
            break
        rep.cuts += 1
        rep.outcomes[outcome] += 1
        n += stride
    else:
        rep.failures.append(f"{sc.name}: no end within {max_ops} flash operations")
    return rep


# ------------------------------------------------------------------------------ the standard scenarios
#: MODEL_DATA frames in flight in the harness's uploads: the pty loses nothing, and a cut at flash
#: operation N leaves the same store whatever the host had queued (the device takes frames in order)
WINDOW = 16


def update_step(image: bytes, confirm: bool = True, chunk: int | None = None, confirm_timeout_s: int = 0) -> Step:
    """A whole update (BEGIN, DATA, COMMIT, INFO, and CONFIRM unless ``confirm`` is False)."""

    def step(client: DeviceClient) -> object:
        return U.update(client, image, confirm=confirm, chunk=chunk, confirm_timeout_s=confirm_timeout_s, window=WINDOW)

    return step


def slots_step(op: P.SlotOp) -> Step:
    return lambda client: U.slots(client, op)


def confirm_step(model_hash: str) -> Step:
    return lambda client: U.confirm(client, model_hash)


def calibrate_step(window_q14: np.ndarray, max_motion_q14: int) -> Step:
    return lambda client: C.calibrate(client, window_q14, max_motion_q14)


def wait_step(seconds: float) -> Step:
    """Idle for ``seconds`` (the device's own timers run), then HELLO."""

    def step(client: DeviceClient) -> object:
        time.sleep(seconds)
        return client.hello()

    return step


def refused_step(image: bytes, code: P.ErrorCode, chunk: int | None = None) -> Step:
    """An update the device must refuse with ``code`` (any other outcome raises)."""

    def step(client: DeviceClient) -> object:
        try:
            U.update(client, image, chunk=chunk, window=WINDOW)
        except U.UpdateRefused as exc:
            if exc.error.code != code:
                raise SparseposeError(f"refused with {exc.error.describe()}, expected {code.name}") from None
            return exc
        raise SparseposeError(f"an image the device must refuse ({code.name}) was accepted")

    return step


def _steps(*steps: Step) -> Step:
    def run(client: DeviceClient) -> object:
        for s in steps:
            s(client)
        return None

    return run


@dataclass(frozen=True)
class Upload:
    """A model the harness sends: its hash and its signed image."""

    model_hash: str
    image: bytes


def standard_scenarios(
    factory: str,
    x: Upload,
    y: Upload,
    windows: tuple[np.ndarray, np.ndarray],
    max_motion_q14: int,
    chunks: tuple[int | None, int | None] = (None, None),
    foreign: Upload | None = None,
) -> list[Scenario]:
    """The scenarios of docs/hub.md ("Power cuts"): ``factory`` is the built-in model's hash, ``x``
    and ``y`` two updates, ``windows`` two still N-pose windows (old and new calibration),
    ``chunks`` the MODEL_DATA sizes of the first and the second update; ``foreign``: an image signed
    with another key, refused at COMMIT (IMAGE_SIGNATURE) after its whole upload."""
    old_cal = gc.golden_calibrate(windows[0], max_motion_q14).mounts
    new_cal = gc.golden_calibrate(windows[1], max_motion_q14).mounts
    first = update_step(x.image, chunk=chunks[0])
    commit_y = update_step(y.image, confirm=False, chunk=chunks[1])
    refused = []
    if foreign is not None:
        refused.append(
            Scenario(
                "refused image",
                refused_step(foreign.image, P.ErrorCode.IMAGE_SIGNATURE, chunk=chunks[1]),
                x.model_hash,
                x.model_hash,
                prepare=first,
            )
        )
    return refused + [
        Scenario("update factory->A", update_step(x.image, chunk=chunks[0]), factory, x.model_hash),
        Scenario("update A->B", update_step(y.image, chunk=chunks[1]), x.model_hash, y.model_hash, prepare=first),
        Scenario("confirm", confirm_step(y.model_hash), x.model_hash, y.model_hash, prepare=first, lead=commit_y),
        Scenario("rollback", slots_step(P.SlotOp.ROLLBACK), y.model_hash, x.model_hash, prepare=first, lead=commit_y),
        Scenario(
            "confirm timeout",
            wait_step(1.4),
            y.model_hash,
            x.model_hash,
            prepare=first,
            lead=update_step(y.image, confirm=False, chunk=chunks[1], confirm_timeout_s=1),
        ),
        Scenario(
            "boot with a trial",
            lambda client: client.hello(),
            y.model_hash,
            x.model_hash,
            prepare=_steps(first, commit_y),
            snapshot_running=True,
        ),
        Scenario("factory", slots_step(P.SlotOp.FACTORY), x.model_hash, factory, prepare=first),
        Scenario(
            "calibration store",
            calibrate_step(windows[1], max_motion_q14),
            x.model_hash,
            x.model_hash,
            prepare=_steps(first, calibrate_step(windows[0], max_motion_q14)),
            old_mounts=old_cal,
            new_mounts=new_cal,
        ),
    ]
