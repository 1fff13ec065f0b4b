"""N-pose calibration in raw-CAN mode (docs/protocol.md 3.11, "Raw-CAN flow").

While a raw-CAN stream runs (``STREAM_START`` with raw mode), the window does not travel in
``SAMPLES`` messages: ``CALIBRATE BEGIN`` with flag bit 0 goes over ISO-TP (answered ``CALIBRATED``
state 2), then the next ``frames`` complete sensor sets on 0x100… are the window. The device sends
no pose frames for them; after the last set it sends ``CALIBRATED`` (or the ERROR) over ISO-TP with
the ``seq`` of the BEGIN, and the stream goes on with the new mounts applied.

:func:`calibrate_raw_can` does that and checks the device's mounts against
``codegen/golden_calib.py`` bit for bit, as :func:`sparsepose.host.calibrate.calibrate` does for the
SAMPLES flow. The status frame's set counter (0x140) counts the window's sets too, so a
:class:`sparsepose.host.stream.RawCanFrames` used around a calibration must be given them
(``sets=``), which keeps its k-th answer matched to its k-th set.
"""

from __future__ import annotations

import time

import numpy as np

from sparsepose.codegen import golden_calib as gc
from sparsepose.core.errors import SparseposeError

from . import protocol as P
from .calibrate import CalibrationState, check_golden, describe_refusal, pack_begin, unpack_calibrated
from .client import DeviceClient, DeviceRejected


def _send_set(client: DeviceClient, sensors_q14: np.ndarray) -> None:
    from .transports.can import RAW_IN_BASE

    for k, q in enumerate(np.asarray(sensors_q14, dtype="<i2")):
        client.transport.send_can(RAW_IN_BASE + k, q.tobytes())  # type: ignore[attr-defined]


def _await_reply(client: DeviceClient, seq: int, n_sensors: int, timeout: float) -> CalibrationState:
    """The CALIBRATED (or ERROR) with ``seq`` that ends the window; other frames are skipped."""
    deadline = time.monotonic() + timeout
    while (remaining := deadline - time.monotonic()) > 0:
        for item in client.transport.recv(remaining):
            if isinstance(item, P.FrameError) or item.seq != seq:
                continue
            if item.type == P.MsgType.ERROR:
                raise DeviceRejected(client.url, P.unpack_error(item.payload))
            if item.type == P.MsgType.CALIBRATED:
                return client._decode(item, lambda b: unpack_calibrated(b, n_sensors), "CALIBRATED")
    raise SparseposeError(
        f"no CALIBRATED with seq {seq} from the device at {client.url} within {timeout:g} s after the raw-CAN window"
    )


def calibrate_raw_can(
    client: DeviceClient,
    window_q14: np.ndarray,
    max_motion_q14: int,
    reference: np.ndarray | None = None,
    timeout: float = 5.0,
    sent: list[int] | None = None,
) -> CalibrationState:
    """Calibrate a device whose raw-CAN stream runs with the window (W, S, 4) Q14 sent as raw sets.

    Returns the device's final state, checked against ``golden_calibrate`` (raises SparseposeError
    naming the refusal otherwise; the calibration in use stays as it was). ``sent``: the set list of
    a :class:`~sparsepose.host.stream.RawCanFrames` on this stream (its ``_sent``), extended by one
    entry (-1) per window set so that its answer count stays aligned."""
    from .transports.can import CanTransport

    if not isinstance(client.transport, CanTransport):
        raise SparseposeError(f"a raw-CAN calibration needs a CAN link, not {client.url}")
    w = np.asarray(window_q14, dtype=np.int16)
    n = client._n_sensors()
    if w.ndim != 3 or w.shape[1:] != (n, 4) or not 1 <= w.shape[0] <= gc.MAX_WINDOW:
        raise SparseposeError(f"an N-pose window must be (1..{gc.MAX_WINDOW}, {n}, 4) Q14, got {w.shape}")
    try:
        frame = client.request(P.MsgType.CALIBRATE, pack_begin(w.shape[0], max_motion_q14, reference, raw_can=True))
        opened = client._decode(frame, lambda b: unpack_calibrated(b, n), "CALIBRATED")
        if opened.state != "collecting" or not opened.raw_can or opened.frames != w.shape[0]:
            raise SparseposeError(
                f"device at {client.url} answered the raw-CAN BEGIN with {opened.to_json()}, not an open raw-CAN window"
            )
        for t in range(w.shape[0]):
            _send_set(client, w[t])
            if sent is not None:
                sent.append(-1)
        state = _await_reply(client, frame.seq, n, timeout)
    except DeviceRejected as exc:
        raise SparseposeError(f"device at {client.url} refused the calibration: {describe_refusal(exc)}") from exc
    return check_golden(client, state, w, max_motion_q14, reference)


def calibrate_in_raw_stream(
    client: DeviceClient, window_q14: np.ndarray, max_motion_q14: int, rate_hz: int = 50
) -> CalibrationState:
    """The whole raw-CAN flow on an idle device (``sparsepose device calibrate --raw-can``): start a
    raw-CAN stream, calibrate through it (:func:`calibrate_raw_can`), stop the stream."""
    client.stream_start(rate_hz, raw_can=True)
    try:
        return calibrate_raw_can(client, window_q14, max_motion_q14)
    finally:
        client.stream_stop()
