"""The producer thread: streams a recording through a device and feeds the view (docs/view.md).

It owns the device link. Frames go out on a fixed schedule (``rate`` Hz, STREAM_FRAME, replies
matched by sequence number, docs/protocol.md 3.5) exactly as ``sparsepose stream`` sends them, and
each answered pose is written to the :class:`~.feed.DeviceFeed` — a row store plus a latest-value
slot — so the view can be as slow as it likes without delaying one frame. A reply later than one
frame period is *late*, one missing after the reply timeout *lost*. At the end of each pass over
the trial the stream is stopped (the device's STREAM_STATS are shown) and, with ``loop``, started
again. Any failure (no device at the URL, a device running another model, a closed link) ends the
thread with a clear message in the feed; the view shows it and the command prints it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from sparsepose.core.errors import SparseposeError

from .. import protocol as P
from ..client import DeviceClient
from ..transports.base import LinkClosed
from .feed import DeviceFeed


def sensor_inputs(world: np.ndarray, info: P.DeviceInfo) -> np.ndarray:
    """Q14 sensor quaternions (N, n_sensors, 4) of world orientations, in the device's INFO order."""
    from sparsepose.core.body import SEGMENT_INDEX
    from sparsepose.core.quantisation import quantize_q14

    s = np.asarray(world, dtype=np.float64)[:, [SEGMENT_INDEX[name] for name in info.sensor_segments]]
    return quantize_q14(s / np.maximum(np.linalg.norm(s, axis=-1, keepdims=True), 1e-12)).astype(np.int16)


def check_device_model(model, info: P.DeviceInfo, url: str) -> None:
    """Refuse a device whose INFO signature differs from the model file shown beside it."""
    from ..verify import signature_mismatch

    diffs = signature_mismatch(model, info)
    if diffs:
        raise SparseposeError(
            f"the device at {url} runs another model than "
            f"{model.meta.get('path', 'the model file')}: " + "; ".join(diffs)
        )


class DeviceStreamer(threading.Thread):
    def __init__(
        self,
        connect: Callable[[], DeviceClient],
        world: np.ndarray,
        rate_hz: float,
        feed: DeviceFeed,
        model=None,
        loop: bool = True,
        reply_timeout: float = 1.0,
    ) -> None:
        super().__init__(name="sparsepose-view-device", daemon=True)
        self._connect = connect
        self._world = world
        self._rate = int(round(rate_hz))
        self.feed = feed
        self._model = model
        self._loop = loop
        self._reply_timeout = reply_timeout
        self._halt = threading.Event()
        self.client: DeviceClient | None = None

    def stop(self, timeout: float = 5.0) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout)

    def run(self) -> None:
        try:
            self._run()
        except SparseposeError as exc:
            self.feed.fail(str(exc))
        except Exception as exc:  # noqa: BLE001 - any failure must reach the page and the terminal, not a thread traceback
            self.feed.fail(f"the device stream stopped: {type(exc).__name__}: {exc}")
        finally:
            if self.client is not None:
                self.client.close()

    def _run(self) -> None:
        if not 1 <= self._rate <= 1000:
            raise SparseposeError(f"--rate {self._rate} must be 1..1000 Hz")
        self.client = client = self._connect()
        info = client.hello()
        if self._model is not None:
            check_device_model(self._model, info, client.url)
        sensors = sensor_inputs(self._world, info)
        self.feed.set_status(
            f"streaming to {client.url} at {self._rate} Hz ({info.build_target}, model {info.model_hash[:12]}…)"
        )
        while not self._halt.is_set():
            self._one_pass(client, sensors)
            self.feed.monitor.add(passes=1)
            if not self._loop:
                break
        self.feed.set_status(f"stream to {client.url} finished")

    def _one_pass(self, client: DeviceClient, sensors: np.ndarray) -> None:
        mon, n, period = self.feed.monitor, len(sensors), 1.0 / self._rate
        transport = client.transport
        client.stream_start(self._rate)
        pending: dict[int, tuple[int, float]] = {}  # seq -> (frame index, send time)
        t0 = time.perf_counter()
        i = 0
        while (i < n or pending) and not self._halt.is_set():
            now = time.perf_counter()
            if i < n and now >= t0 + i * period:
                seq = client.next_seq()
                try:
                    transport.send(P.build_raw(P.MsgType.STREAM_FRAME, seq, P.pack_stream_frame(i, sensors[i])))
                except LinkClosed as exc:
                    raise SparseposeError(f"link to {client.url} closed during the stream at frame {i}: {exc}") from exc
                pending[seq] = (i, now)
                mon.on_sent()
                i += 1
                continue
            wait = (t0 + i * period - now) if i < n else 0.02
            try:
                items = transport.recv(max(0.0, min(wait, 0.02)))
            except LinkClosed as exc:
                raise SparseposeError(f"link to {client.url} closed during the stream: {exc}") from exc
            now = time.perf_counter()
            for item in items:
                self._handle(client, item, pending, now, period)
            expired = [s for s, (_, sent_at) in pending.items() if now - sent_at > self._reply_timeout]
            for s in expired:
                del pending[s]
            if expired:
                mon.add(lost=len(expired))
        try:
            mon.set_device_stats(client.stream_stop())
        except SparseposeError as exc:
            mon.set_device_stats({"error": str(exc)})

    def _handle(
        self, client: DeviceClient, item: P.Frame | P.FrameError, pending: dict, now: float, period: float
    ) -> None:
        mon = self.feed.monitor
        if isinstance(item, P.FrameError):
            if item.code == P.ErrorCode.BAD_CRC:
                mon.add(crc_errors=1)
            return
        if item.seq not in pending:
            return
        idx, sent_at = pending.pop(item.seq)
        if item.type == P.MsgType.ERROR:
            mon.add(device_errors=1)
            if P.unpack_error(item.payload).code == P.ErrorCode.NOT_STREAMING:  # the device was reset
                mon.add(restarts=1)
                client.stream_start(self._rate)
            return
        try:
            pose = P.unpack_stream_pose(item.payload)
        except P.FrameError as exc:
            raise SparseposeError(f"device at {client.url} sent a malformed STREAM_POSE: {exc}") from exc
        rtt = now - sent_at
        mon.on_answer(rtt, rtt > period)
        self.feed.publish(idx, P.unit_pose(pose.pose))
