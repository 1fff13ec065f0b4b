"""N-pose calibration of a device over the link, and checks from simulated raw sensor readings.

``CALIBRATE`` (docs/protocol.md 3.11) opens a window (BEGIN), carries its frames (SAMPLES, as many
per message as fit in 512 bytes) and the device answers ``CALIBRATED`` with its state and mounting
offsets, or ``ERROR`` NOT_STILL / SENSOR_MISSING / BAD_INPUT. The device computes what
``codegen/golden_calib.py`` computes; :func:`calibrate` checks that the mounts it reports are the
golden model's, bit for bit.

``--raw-sensors`` (:func:`raw_inputs`): the host turns a recording's segment orientations into what
real IMUs would read — a seeded random mounting offset per sensor and the noise model of
``sparsepose.core.sensors`` — calibrates the device with a still N-pose window of the same
simulated sensors, and then checks each pose against ``golden_calib.infer_raw`` (bit-exact) and the
float model run on the float-calibrated readings (``calibrate_mounts`` of the window's mean).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from sparsepose.codegen import golden
from sparsepose.codegen import golden_calib as gc
from sparsepose.core import quaternion as qt
from sparsepose.core import sensors as S
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import Q_ONE, quantize_q14

from . import protocol as P
from .client import DeviceClient, DeviceRejected

OP_QUERY, OP_BEGIN, OP_SAMPLES, OP_CLEAR = 0, 1, 2, 3
FLAG_RAW_CAN, FLAG_REFERENCE = 1, 2
BEGIN_SIZE, SAMPLES_HEADER, REPLY_HEADER = 8, 4, 16
STATES = {0: "not calibrated", 1: "calibrated", 2: "collecting"}
#: BAD_INPUT details of CALIBRATE (SP_DETAIL_CALIB_* in firmware/src/sp_calib_msg.h)
DETAIL_TEXT = {
    101: "unknown CALIBRATE op",
    102: "unknown flag bits or a reserved byte not 0",
    103: "window frames 0 or above 32768, or more SAMPLES than the window needs",
    104: "a raw-CAN window needs a running raw-CAN stream",
}
DEFAULT_WINDOW = 48  # 2 s at the 24 Hz of the default data
DEFAULT_STILL_DEG = 30.0  # passes the paper's white heading noise (4.51 deg) over 48 frames, refuses walking
DEFAULT_MOUNT_DEG = 45.0


@dataclass(frozen=True)
class CalibrationState:
    """The CALIBRATED payload: the device's calibration (or its open window)."""

    state: str
    persistent: bool
    store: bool
    raw_can: bool
    frames_received: int
    frames: int  # the open window's size, or the frames of the calibration in use
    motion_q14: int
    max_motion_q14: int
    seq: int
    mounts: np.ndarray  # (S, 4) int16 Q14

    @property
    def calibrated(self) -> bool:
        return self.state == "calibrated"

    def to_json(self) -> dict:
        return {
            "state": self.state,
            "persistent": self.persistent,
            "store": self.store,
            "raw_can": self.raw_can,
            "frames_received": self.frames_received,
            "frames": self.frames,
            "motion_q14": self.motion_q14,
            "motion_deg": round(gc.deg_of_motion_q14(self.motion_q14), 3),
            "max_motion_q14": self.max_motion_q14,
            "record_seq": self.seq,
            "mounts_q14": self.mounts.astype(int).tolist(),
        }


def pack_small(op: int) -> bytes:
    return struct.pack("<BBH", op, 0, 0)


def pack_begin(frames: int, max_motion_q14: int, reference: np.ndarray | None = None, raw_can: bool = False) -> bytes:
    flags = (FLAG_RAW_CAN if raw_can else 0) | (FLAG_REFERENCE if reference is not None else 0)
    out = struct.pack("<BBHHH", OP_BEGIN, flags, frames, max_motion_q14, 0)
    return out + (P.pack_quats(reference) if reference is not None else b"")


def pack_samples(frames_q14: np.ndarray) -> bytes:
    f = np.asarray(frames_q14, dtype=np.int16)
    return struct.pack("<BBH", OP_SAMPLES, f.shape[0], 0) + P.pack_quats(f.reshape(-1, 4))


def unpack_calibrated(payload: bytes, n_sensors: int) -> CalibrationState:
    if len(payload) != REPLY_HEADER + 8 * n_sensors:
        raise P.FrameError(
            P.ErrorCode.BAD_LENGTH,
            f"CALIBRATED payload of {len(payload)} bytes, expected {REPLY_HEADER + 8 * n_sensors}",
        )
    state, flags, ns, _, got, frames, motion, limit, seq = struct.unpack_from("<BBBBHHHHI", payload)
    if ns != n_sensors:
        raise P.FrameError(P.ErrorCode.BAD_LENGTH, f"CALIBRATED for {ns} sensors, the device has {n_sensors}")
    return CalibrationState(
        STATES.get(state, f"unknown({state})"),
        bool(flags & 1),
        bool(flags & 2),
        bool(flags & 4),
        got,
        frames,
        motion,
        limit,
        seq,
        P.unpack_quats(payload[REPLY_HEADER:], ns),
    )


def frames_per_message(n_sensors: int) -> int:
    return min(255, (P.MAX_PAYLOAD - SAMPLES_HEADER) // (8 * n_sensors))


def _request(client: DeviceClient, payload: bytes) -> CalibrationState:
    n = client._n_sensors()
    frame = client.request(P.MsgType.CALIBRATE, payload)
    return client._decode(frame, lambda b: unpack_calibrated(b, n), "CALIBRATED")


def query(client: DeviceClient) -> CalibrationState:
    return _request(client, pack_small(OP_QUERY))


def clear(client: DeviceClient) -> CalibrationState:
    return _request(client, pack_small(OP_CLEAR))


def describe_refusal(exc: DeviceRejected) -> str:
    """A calibration refusal in words (NOT_STILL in degrees, the missing sensor by index)."""
    e = exc.error
    if e.code == P.ErrorCode.NOT_STILL:
        return f"the N-pose window moved {gc.deg_of_motion_q14(e.detail):.1f} deg (sin(θ/2) = {e.detail} Q14)"
    if e.code == P.ErrorCode.SENSOR_MISSING:
        return f"sensor {e.detail} gave no reading (NaN-like) in the N-pose window"
    if e.code == P.ErrorCode.BAD_INPUT and e.detail in DETAIL_TEXT:
        return DETAIL_TEXT[e.detail]
    return e.describe()


def calibrate(
    client: DeviceClient, window_q14: np.ndarray, max_motion_q14: int, reference: np.ndarray | None = None
) -> CalibrationState:
    """Send an N-pose window (W, S, 4) Q14; the device's final state, checked against the golden model.

    Raises SparseposeError naming the refusal (the device's calibration in use stays as it was)."""
    w = np.asarray(window_q14, dtype=np.int16)
    n = client._n_sensors()
    if w.ndim != 3 or w.shape[1:] != (n, 4) or not 1 <= w.shape[0] <= gc.MAX_WINDOW:
        raise SparseposeError(f"an N-pose window must be (1..{gc.MAX_WINDOW}, {n}, 4) Q14, got {w.shape}")
    step = frames_per_message(n)
    try:
        state = _request(client, pack_begin(w.shape[0], max_motion_q14, reference))
        for i in range(0, w.shape[0], step):
            state = _request(client, pack_samples(w[i : i + step]))
    except DeviceRejected as exc:
        raise SparseposeError(f"device at {client.url} refused the calibration: {describe_refusal(exc)}") from exc
    return check_golden(client, state, w, max_motion_q14, reference)


def check_golden(
    client: DeviceClient,
    state: CalibrationState,
    window_q14: np.ndarray,
    max_motion_q14: int,
    reference: np.ndarray | None = None,
) -> CalibrationState:
    """``state`` when the device is calibrated with exactly the mounts ``golden_calibrate`` gives for
    the window it was sent; else SparseposeError naming both."""
    want = gc.golden_calibrate(window_q14, max_motion_q14, reference)
    if not state.calibrated or not np.array_equal(state.mounts, want.mounts):
        raise SparseposeError(
            f"device at {client.url} reports mounts {state.mounts.tolist()} ({state.state}), the golden model "
            f"{want.mounts.tolist()}: the device's calibration is not the golden one"
        )
    return state


# ---------------------------------------------------------------------------------- simulated sensors


@dataclass(frozen=True)
class RawInputs:
    """Simulated readings of one recording's sensors and the float reference of their calibration."""

    window_q14: np.ndarray  # (W, S, 4) N-pose window
    readings_q14: np.ndarray  # (N, S, 4) the check frames
    readings: np.ndarray  # (N, S, 4) float
    float_mounts: np.ndarray  # (S, 4) calibrate_mounts of the window's mean
    true_mounts: np.ndarray  # (S, 4) the simulated mounting offsets
    noise: S.NoiseModel
    seed: int


def _q14(q: np.ndarray) -> np.ndarray:
    return quantize_q14(qt.normalize(q)).astype(np.int16)


def raw_inputs(
    segments: np.ndarray,
    npose_segments: np.ndarray,
    noise: S.NoiseModel,
    seed: int,
    max_mount_deg: float = DEFAULT_MOUNT_DEG,
) -> RawInputs:
    """Readings of sensors on ``segments`` (N, S, 4) and of a still window ``npose_segments`` (W, S, 4):
    one seeded set of random mounts for both, independent noise per frame."""
    seg = np.asarray(segments, dtype=np.float64)
    npose = np.asarray(npose_segments, dtype=np.float64)
    both = np.concatenate([npose, seg], axis=0)
    readings, mounts = S.simulate_raw(both, max_mount_deg, noise, seed)
    window, check = readings[: len(npose)], readings[len(npose) :]
    float_mounts = S.calibrate_mounts(S.npose_mean(window))
    return RawInputs(_q14(window), _q14(check), check, float_mounts, mounts, noise, seed)


def npose_window(ds, subject: int, frames: int, trial: int | None = None, start: int = 0) -> np.ndarray:
    """World orientations (W, 23, 4) of a still N-pose period: ``frames`` frames of ``trial`` from
    ``start`` (a recording's own standing period), or the subject's calibration pose held still."""
    if frames < 1 or frames > gc.MAX_WINDOW:
        raise SparseposeError(f"--npose-frames must be 1..{gc.MAX_WINDOW}, not {frames}")
    if trial is None:
        assert ds.npose is not None
        return np.repeat(np.asarray(ds.npose[subject], dtype=np.float64)[None], frames, axis=0)
    if not 0 <= trial < len(ds.trials):
        raise SparseposeError(f"--npose-trial {trial}: the data has trials 0..{len(ds.trials) - 1}")
    tr = ds.trials[trial]
    if start < 0 or tr.start + start + frames > tr.stop:
        raise SparseposeError(
            f"--npose-start {start} + {frames} frames runs past trial {trial} ({tr.stop - tr.start} frames)"
        )
    return np.asarray(ds.quat[tr.start + start : tr.start + start + frames], dtype=np.float64)


def prepare_raw(model, raw: RawInputs, mounts_q14: np.ndarray):
    """The ``verify`` inputs for a calibrated device: (readings Q14, golden poses, float poses)."""

    def prepare(im: golden.IntegerModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        codes = gc.raw_codes(raw.readings_q14, mounts_q14)
        keep = np.flatnonzero(codes == golden.SP_OK)
        readings = raw.readings_q14[keep]
        expected = gc.infer_raw(im, mounts_q14, readings) if len(keep) else np.zeros((0, 23, 4), np.int16)
        segments = S.sensor_to_segment(raw.readings[keep], raw.float_mounts)
        return readings, expected, model.predict(segments), keep

    return prepare


def mounts_deg(a_q14: np.ndarray, b: np.ndarray) -> float:
    """Largest angle (degrees) between Q14 mounts and float ones (reports)."""
    return float(np.max(np.rad2deg(qt.angle_between(np.asarray(a_q14, dtype=np.float64) / Q_ONE, b))))
