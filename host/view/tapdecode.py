"""Decoding what the tap sees: bytes of one direction → protocol messages (docs/protocol.md 2, 5).

Two framings, one output. On a COBS byte stream (serial, pty, TCP) the bytes go through the
host codec's :class:`~sparsepose.host.protocol.Deframer` — the same receiver ``sparsepose stream``
uses — so a frame the client or the device would reject (CRC, COBS, length) is reported as
:class:`Undecodable` with that :class:`~sparsepose.host.protocol.ErrorCode` name. On an SLCAN line
(5.2) the ASCII lines ``tIIILDD..`` are CAN frames: on the ISO-TP identifiers (requests
``0x6A0``, replies ``0x6A8`` by default) single, first and consecutive frames are reassembled into
raw frames (flow control is skipped; a wrong consecutive sequence number is ``ISOTP_SEQUENCE``),
then parsed like any raw frame; raw-CAN streaming (5.3) gives :class:`RawSensors` for a complete
set of ``0x100 + i`` sensor frames (complete when sensor ``n_sensors − 1`` arrives) and
:class:`RawPose` for the ``0x120 + s`` segment frames closed by ``0x140`` (or an error ``0x141``).

A *gap* (chunks the decoder was too slow for, dropped for the view) resets the partial frame
of that direction, so what follows decodes from the next delimiter on.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from .. import protocol as P

ISOTP_REQUEST_ID, ISOTP_REPLY_ID = 0x6A0, 0x6A8
RAW_SENSOR_BASE, RAW_POSE_BASE, RAW_STATUS, RAW_ERROR = 0x100, 0x120, 0x140, 0x141
#: SLCAN lines longer than this (a ``t`` frame is at most 1 + 3 + 1 + 16 = 21) are garbage
MAX_SLCAN_LINE = 64


@dataclass(frozen=True)
class Message:
    """A protocol frame seen going ``direction`` (tap.TO_DEVICE or TO_CLIENT), read at ``t``."""

    direction: int
    t: float
    frame: P.Frame


@dataclass(frozen=True)
class Undecodable:
    """Bytes that are no valid frame: ``reason`` is an ErrorCode name or an ISO-TP / SLCAN fault."""

    direction: int
    t: float
    reason: str


@dataclass(frozen=True)
class RawSensors:
    """A complete raw-CAN sensor set (client → device): Q14 quaternions in INFO order."""

    t: float
    quats: np.ndarray


@dataclass(frozen=True)
class RawPose:
    """A raw-CAN reply: the 23 segments and the frame counter, or the error code of ``0x141``."""

    t: float
    counter: int
    pose: np.ndarray | None
    error: int = 0


Event = Message | Undecodable | RawSensors | RawPose


class CobsDecoder:
    """One direction of a COBS byte stream."""

    def __init__(self, direction: int) -> None:
        self.direction = direction
        self._deframer = P.Deframer()

    def feed(self, t: float, data: bytes, gap: bool = False) -> list[Event]:
        if gap:
            self._deframer.buf.clear()
            self._deframer.overflow = False
        out: list[Event] = []
        for item in self._deframer.feed(data):
            if isinstance(item, P.FrameError):
                out.append(Undecodable(self.direction, t, item.code.name))
            else:
                out.append(Message(self.direction, t, item))
        return out


@dataclass
class _Isotp:
    total: int = 0
    next_sn: int = 1
    buf: bytearray = field(default_factory=bytearray)
    active: bool = False


class SlcanDecoder:
    """One direction of an SLCAN line: ISO-TP messages and raw-CAN frames of docs/protocol.md 5."""

    def __init__(self, direction: int, n_sensors: int, isotp_id: int) -> None:
        self.direction = direction
        self.n_sensors = n_sensors
        self.isotp_id = isotp_id
        self._line = bytearray()
        self._isotp = _Isotp()
        self._sensors: dict[int, np.ndarray] = {}
        self._segments = np.zeros((P.POSE_SEGMENTS, 4), np.int16)
        self._have = np.zeros(P.POSE_SEGMENTS, bool)

    def feed(self, t: float, data: bytes, gap: bool = False) -> list[Event]:
        if gap:
            self._line.clear()
            self._isotp = _Isotp()
        out: list[Event] = []
        for b in data:
            if b in (0x0D, 0x07):  # "\r" ends a line, "\a" is an SLCAN error reply
                if b == 0x07:
                    out.append(Undecodable(self.direction, t, "SLCAN_ERROR"))
                line, self._line = bytes(self._line), bytearray()
                self._line_event(t, line, out)
            elif b == 0x00:  # never SLCAN text: a COBS peer, or a discarded partial line
                self._line.clear()
            elif b != 0x0A and len(self._line) < MAX_SLCAN_LINE:
                self._line.append(b)
        return out

    def _line_event(self, t: float, line: bytes, out: list[Event]) -> None:
        if not line.startswith(b"t"):
            return  # acks ("z", ""), commands (O, S6, V, ...), extended or remote frames
        try:
            can_id = int(line[1:4], 16)
            dlc = int(line[4:5], 16)
            data = bytes.fromhex(line[5 : 5 + 2 * dlc].decode("ascii"))
        except ValueError:
            out.append(Undecodable(self.direction, t, "SLCAN_LINE"))
            return
        if len(data) != dlc or dlc > 8:
            out.append(Undecodable(self.direction, t, "SLCAN_LINE"))
            return
        if can_id == self.isotp_id:
            self._isotp_frame(t, data, out)
        elif RAW_SENSOR_BASE <= can_id < RAW_SENSOR_BASE + P.MAX_SENSORS and dlc == 8:
            self._raw_sensor(t, can_id - RAW_SENSOR_BASE, data, out)
        elif RAW_POSE_BASE <= can_id < RAW_POSE_BASE + P.POSE_SEGMENTS and dlc == 8:
            self._segments[can_id - RAW_POSE_BASE] = np.frombuffer(data, "<i2")
            self._have[can_id - RAW_POSE_BASE] = True
        elif can_id == RAW_STATUS and dlc == 8:
            (counter,) = struct.unpack_from("<I", data, 0)
            pose = self._segments.copy() if self._have.all() else None
            out.append(RawPose(t, counter, pose))
            self._have[:] = False
        elif can_id == RAW_ERROR and dlc >= 2:
            (code,) = struct.unpack_from("<h", data, 0)
            out.append(RawPose(t, -1, None, code))
            self._have[:] = False

    def _raw_sensor(self, t: float, i: int, data: bytes, out: list[Event]) -> None:
        self._sensors[i] = np.frombuffer(data, "<i2").astype(np.int16)
        if i == self.n_sensors - 1:
            if all(k in self._sensors for k in range(self.n_sensors)):
                out.append(RawSensors(t, np.stack([self._sensors[k] for k in range(self.n_sensors)])))
            self._sensors.clear()

    def _isotp_frame(self, t: float, data: bytes, out: list[Event]) -> None:
        if not data:
            return
        pci, st = data[0] >> 4, self._isotp
        if pci == 0:  # single frame
            n = data[0] & 0x0F
            self._raw(t, data[1 : 1 + n], out)
            st.active = False
        elif pci == 1 and len(data) >= 2:  # first frame
            st.total = ((data[0] & 0x0F) << 8) | data[1]
            st.buf = bytearray(data[2:])
            st.next_sn, st.active = 1, True
        elif pci == 2:  # consecutive frame
            if not st.active:
                return
            if data[0] & 0x0F != st.next_sn:
                out.append(Undecodable(self.direction, t, "ISOTP_SEQUENCE"))
                st.active = False
                return
            st.buf += data[1:]
            st.next_sn = (st.next_sn + 1) & 0x0F
            if len(st.buf) >= st.total:
                st.active = False
                self._raw(t, bytes(st.buf[: st.total]), out)
        # pci 3: flow control of the other direction's message, nothing to decode

    def _raw(self, t: float, raw: bytes, out: list[Event]) -> None:
        try:
            out.append(Message(self.direction, t, P.parse_raw(raw)))
        except P.FrameError as exc:
            out.append(Undecodable(self.direction, t, exc.code.name))
