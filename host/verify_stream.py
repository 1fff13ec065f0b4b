"""The stream part of ``sparsepose verify``: a trial through STREAM_FRAME against the golden stream.

A model with motion features (:mod:`sparsepose.core.motion`) answers a stream frame with the
motion since the frame Δ earlier *of that stream*, so INFER (stateless, zero motion) does not test
it. This check starts a stream at the trial's rate, sends the trial's frames in time order, one
request at a time and without retries (a repeated frame would be pushed into the device's history
twice), and compares every STREAM_POSE with :func:`sparsepose.codegen.golden_history.infer_stream`
(the golden model fed by the golden history: features, then push) bit for bit. Frames with an
invalid sensor quaternion are left out of the stream before it starts (the device would answer them
with an ERROR and push nothing). With ``smooth`` the stream asks for the device's output smoother
(STREAM_START flag bit 1) and the expected answers pass through
:func:`sparsepose.codegen.golden_smooth.smooth_stream`: this is how ``verify --smooth`` checks the
smoother, for any model.
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import protocol as P
from .client import DeviceClient, DeviceRejected


def stream_rate(frame_rate: float) -> int:
    """The STREAM_START ``rate_hz`` of a recording (1..1000, rounded)."""
    return int(min(1000, max(1, round(float(frame_rate)))))


def verify_stream(client: DeviceClient, im, world: np.ndarray, rate_hz: int, smooth: int = 0) -> dict:
    """Stream ``world`` (T, 23 or n_sensors, 4) float orientations of one trial, in order, at
    ``rate_hz`` (``smooth``: with the device's output smoother); the result block ``stream`` of
    ``verify`` (its ``failures`` name what differed)."""
    from sparsepose.codegen import golden, golden_history, golden_smooth

    sensors = golden.sensors_from_world(im, world).astype(np.int64)
    sensors = sensors[golden.validate(sensors) == golden.SP_OK]
    if len(sensors) == 0:
        raise SparseposeError("no valid stream frames (every frame has an invalid sensor quaternion)")
    expected = golden_history.infer_stream(im, sensors, rate_hz)  # refuses a Δ the device cannot hold
    if smooth:
        expected = golden_smooth.smooth_stream(expected, rate_hz, golden_smooth.smoothed_segments(im), int(smooth))
    failures: list[str] = []
    device = np.zeros_like(expected)
    answered = np.zeros(len(sensors), dtype=bool)
    client.stream_start(rate_hz, smooth=smooth)
    try:
        for i, q in enumerate(sensors):
            try:
                frame = client.request(P.MsgType.STREAM_FRAME, P.pack_stream_frame(i, q), retries=0)
            except DeviceRejected as exc:
                failures.append(f"stream frame {i} got an ERROR reply ({exc}); the stream check stopped there")
                break
            pose = P.unpack_stream_pose(frame.payload)
            if pose.frame_index != i:
                failures.append(f"stream frame {i} was answered with frame index {pose.frame_index}")
                break
            device[i], answered[i] = pose.pose, True
    finally:
        stats = client.stream_stop()
    mismatch = np.any(device != expected, axis=(1, 2)) & answered
    if mismatch.any():
        first = int(np.flatnonzero(mismatch)[0])
        failures.append(
            f"{int(mismatch.sum())} of {len(sensors)} stream frames differ from the golden model with the golden "
            f"history{' and the golden smoother' if smooth else ''} (first: {first})"
        )
    return {
        "frames": int(len(sensors)),
        "answered": int(answered.sum()),
        "rate_hz": int(rate_hz),
        "history_frames": golden_history.stream_depth(im, rate_hz),
        "motion": bool(im.motion_delta_us),
        "smoothed": bool(smooth),
        "smoother_stages": int(smooth),
        "bit_exact": bool(answered.all()) and not bool(mismatch.any()),
        "mismatched_frames": int(mismatch.sum()),
        "device_stats": stats,
        "failures": failures,
    }
