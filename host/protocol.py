"""The sparsepose device protocol, host side: CRC, COBS, frame header and message payloads.

docs/protocol.md is the specification; this module and ``firmware/src/protocol.c`` implement it.
Pure Python + numpy. Everything little-endian.

A *raw frame* is ``header (6 bytes) + payload + CRC-16/CCITT-FALSE (2 bytes, little-endian)``.
Over a byte stream (serial) it travels COBS-encoded and terminated by one 0x00 byte; over CAN the
raw frame is the ISO-TP message.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core.body import NUM_SEGMENTS, SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import INFER_ERRORS, MODEL_KIND_IDS, Q_ONE, SMOOTH_MAX_STAGES, SP_OK

PROTOCOL_VERSION = 1
HEADER_SIZE = 6
CRC_SIZE = 2
MAX_PAYLOAD = 512
MAX_RAW_FRAME = HEADER_SIZE + MAX_PAYLOAD + CRC_SIZE  # 520
MAX_ENCODED_FRAME = MAX_RAW_FRAME + (MAX_RAW_FRAME + 253) // 254  # COBS overhead, without the 0x00
DELIMITER = 0x00
MAX_SENSORS = NUM_SEGMENTS
POSE_SEGMENTS = NUM_SEGMENTS
SEQ_UNSOLICITED = 0xFFFF  # sequence number of device messages that answer no request

_HEADER = struct.Struct("<BBHH")


class MsgType(enum.IntEnum):
    HELLO = 0x01
    PING = 0x02
    INFER = 0x03
    STREAM_START = 0x04
    STREAM_FRAME = 0x05
    STREAM_STOP = 0x06
    RESET = 0x07
    STATS = 0x08
    CALIBRATE = 0x09
    MODEL_BEGIN = 0x0A  # model update, docs/protocol.md 3.12
    MODEL_DATA = 0x0B
    MODEL_COMMIT = 0x0C
    MODEL_CONFIRM = 0x0D
    MODEL_SLOTS = 0x0E
    INFO = 0x81
    PONG = 0x82
    POSE = 0x83
    STREAM_STARTED = 0x84
    STREAM_POSE = 0x85
    STREAM_STATS = 0x86
    RESET_ACK = 0x87
    LINK_STATS = 0x88
    CALIBRATED = 0x89
    MODEL_READY = 0x8A
    MODEL_ACK = 0x8B
    SLOT_TABLE = 0x8E  # the reply of MODEL_COMMIT, MODEL_CONFIRM and MODEL_SLOTS
    ERROR = 0xFF


REPLY_OF = {
    MsgType.HELLO: MsgType.INFO,
    MsgType.PING: MsgType.PONG,
    MsgType.INFER: MsgType.POSE,
    MsgType.STREAM_START: MsgType.STREAM_STARTED,
    MsgType.STREAM_FRAME: MsgType.STREAM_POSE,
    MsgType.STREAM_STOP: MsgType.STREAM_STATS,
    MsgType.RESET: MsgType.RESET_ACK,
    MsgType.STATS: MsgType.LINK_STATS,
    MsgType.CALIBRATE: MsgType.CALIBRATED,
    MsgType.MODEL_BEGIN: MsgType.MODEL_READY,
    MsgType.MODEL_DATA: MsgType.MODEL_ACK,
    MsgType.MODEL_COMMIT: MsgType.SLOT_TABLE,
    MsgType.MODEL_CONFIRM: MsgType.SLOT_TABLE,
    MsgType.MODEL_SLOTS: MsgType.SLOT_TABLE,
}


class ErrorCode(enum.IntEnum):
    BAD_CRC = 1
    BAD_LENGTH = 2
    UNKNOWN_TYPE = 3
    BAD_INPUT = 4
    BUSY = 5
    WRONG_VERSION = 6
    BAD_FRAME = 7
    OVERRUN = 8
    NOT_STREAMING = 9
    INTERNAL = 10
    NOT_STILL = 16
    SENSOR_MISSING = 17
    NOT_CALIBRATING = 18
    STORE_FAILED = 19
    NO_STORE = 24  # model update, docs/protocol.md 3.12
    IMAGE_HEADER = 25
    IMAGE_VERSION = 26
    IMAGE_KIND = 27
    IMAGE_ABI = 28
    IMAGE_TARGET = 29
    IMAGE_TOO_BIG = 30
    NOT_UPDATING = 31
    UPDATE_OFFSET = 32
    IMAGE_INCOMPLETE = 33
    IMAGE_HASH = 34
    IMAGE_UNSIGNED = 35
    IMAGE_SIGNATURE = 36
    IMAGE_SECTIONS = 37
    IMAGE_SELFTEST = 38
    UPDATE_STATE = 39


ERROR_TEXT = {
    ErrorCode.BAD_CRC: "frame CRC mismatch",
    ErrorCode.BAD_LENGTH: "length field or payload size wrong for the message type",
    ErrorCode.UNKNOWN_TYPE: "unknown message type",
    ErrorCode.BAD_INPUT: "sensor input rejected by the inference (not unit, out of range or NaN-like)",
    ErrorCode.BUSY: "device busy (a stream is running)",
    ErrorCode.WRONG_VERSION: "protocol version not supported by the device",
    ErrorCode.BAD_FRAME: "invalid COBS encoding",
    ErrorCode.OVERRUN: "frame longer than the maximum frame size",
    ErrorCode.NOT_STREAMING: "stream frame or stop without a running stream",
    ErrorCode.INTERNAL: "internal device error",
    ErrorCode.NOT_STILL: "the N-pose calibration window moved too much",
    ErrorCode.SENSOR_MISSING: "a sensor gave no reading in the calibration window",
    ErrorCode.NOT_CALIBRATING: "calibration frames without an open window",
    ErrorCode.STORE_FAILED: "the flash store failed",
    ErrorCode.NO_STORE: "the board has no flash store: it runs only its factory model",
    ErrorCode.IMAGE_HEADER: "the image header is malformed",
    ErrorCode.IMAGE_VERSION: "the image format version is not supported",
    ErrorCode.IMAGE_KIND: "the firmware has no kernels for the image's model kind",
    ErrorCode.IMAGE_ABI: "the image is for another firmware ABI version",
    ErrorCode.IMAGE_TARGET: "the image is for another core or board",
    ErrorCode.IMAGE_TOO_BIG: "the image does not fit",
    ErrorCode.NOT_UPDATING: "no upload is open",
    ErrorCode.UPDATE_OFFSET: "model data at an unexpected offset",
    ErrorCode.IMAGE_INCOMPLETE: "the upload is incomplete",
    ErrorCode.IMAGE_HASH: "the payload does not match the header's SHA-512 digest",
    ErrorCode.IMAGE_UNSIGNED: "the image is not signed",
    ErrorCode.IMAGE_SIGNATURE: "the signature does not verify",
    ErrorCode.IMAGE_SECTIONS: "a section of the image is missing, malformed or inconsistent",
    ErrorCode.IMAGE_SELFTEST: "a self-test vector of the image gave another pose on the device",
    ErrorCode.UPDATE_STATE: "the update state does not allow this request",
}

#: The model-update refusals (docs/protocol.md 3.12): code -> detail -> what the user reads after
#: "the device refused the image: "; ``{d}`` is the detail value. A detail not listed uses the
#: code's ERROR_TEXT.
UPDATE_ERROR_CODES = frozenset(range(ErrorCode.NO_STORE, ErrorCode.UPDATE_STATE + 1))
UPDATE_DETAIL_TEXT: dict[int, dict[int, str]] = {
    ErrorCode.NO_STORE: {0: "the board has no flash store, so it runs only its factory model"},
    ErrorCode.IMAGE_HEADER: {
        1: "the header's magic is not SPMI (not a sparsepose model image)",
        2: "the header size is wrong",
        3: "the header's flags or reserved bytes are not the ones this firmware knows",
        4: "the image has no sections or no self-test vectors",
    },
    ErrorCode.IMAGE_VERSION: {-1: "the image format version is not supported (the device reads version {d})"},
    ErrorCode.IMAGE_KIND: {-1: "this firmware has no kernels for the image's model kind ({d}: {kind})"},
    ErrorCode.IMAGE_ABI: {-1: "the image is for another firmware ABI (the device's ABI version is {d})"},
    ErrorCode.IMAGE_TARGET: {1: "the image is for another core", 2: "the image is for another board"},
    ErrorCode.IMAGE_TOO_BIG: {
        1: "the image does not fit a flash slot",
        2: "the model does not fit the device's workspace",
    },
    ErrorCode.NOT_UPDATING: {-1: "no upload is open (the device was reset, or the upload was abandoned)"},
    ErrorCode.UPDATE_OFFSET: {-1: "model data at an offset the device did not expect, or past the payload"},
    ErrorCode.IMAGE_INCOMPLETE: {-1: "the upload is incomplete ({d} bytes missing)"},
    ErrorCode.IMAGE_HASH: {-1: "the payload does not match the header's SHA-512 digest (damaged or altered)"},
    ErrorCode.IMAGE_UNSIGNED: {-1: "the image is not signed (sign it: --key KEY)"},
    ErrorCode.IMAGE_SIGNATURE: {
        1: "the signature does not verify with the device's key",
        2: "the device has no signing key built in (build it with --key KEY.pub)",
    },
    ErrorCode.IMAGE_SECTIONS: {-1: "section {d} of the image is missing, malformed or inconsistent"},
    ErrorCode.IMAGE_SELFTEST: {-1: "self-test vector {d} gave another pose than the golden model's"},
    ErrorCode.UPDATE_STATE: {
        1: "a model is on trial: confirm or roll it back first",
        2: "no model is on trial",
        3: "the model on trial has another hash",
        4: "no model is on trial to roll back",
        5: "a stream is running",
    },
}


def update_error_text(code: int, detail: int) -> str:
    """What a model-update refusal means, with its detail (docs/protocol.md 3.12 error table)."""
    texts = UPDATE_DETAIL_TEXT.get(code, {})
    text = texts.get(detail, texts.get(-1))
    if text is None:
        try:
            return ERROR_TEXT[ErrorCode(code)] + (f" (detail {detail})" if detail else "")
        except ValueError:
            return f"unknown error code {code} (detail {detail})"
    return text.format(d=detail, kind=KIND_NAMES.get(detail, "unknown"))


# Detail values of ERROR BAD_INPUT: the sp_infer error codes (sparsepose.core.quantisation, C sp_scheme.h).
INFER_ERROR_TEXT = {e.value: e.text for e in INFER_ERRORS if e.value != SP_OK}
KIND_NAMES = {v: k for k, v in MODEL_KIND_IDS.items()}
#: BAD_INPUT details of STREAM_START (SP_DETAIL_STREAM_* in firmware/src/sp_protocol.h), checked in this order
STREAM_START_ERROR_TEXT = {
    1: "rate_hz must be 1..1000 (and, for a model with motion features, its Δ at most 8 frames: docs/protocol.md 3.4)",
    2: "flag bits 3-7 and the reserved byte must be 0, bit 2 only with bit 1 "
    "(an older firmware: bits 1-2, the smoother, too)",
    3: "raw-CAN mode needs the CAN link",
}
#: the i16 code of raw-CAN error frame 0x141 for an incomplete set (SP_CAN_RAW_INCOMPLETE); other
#: codes are sp_infer's (INFER_ERROR_TEXT)
RAW_INCOMPLETE = -100
CYCLE_UNITS = {0: "cycles", 1: "us", 2: "instructions"}


# ---------------------------------------------------------------------------------------------
# CRC-16/CCITT-FALSE
# ---------------------------------------------------------------------------------------------
def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
        table.append(crc)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor (check 0x29B1)."""
    table = _CRC_TABLE
    for b in bytes(data):
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


# ---------------------------------------------------------------------------------------------
# COBS
# ---------------------------------------------------------------------------------------------
def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result contains no 0x00 byte (delimiter not added)."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


class CobsError(ValueError):
    """Invalid COBS data (a zero byte, or a code byte pointing past the end)."""


def cobs_decode(data: bytes) -> bytes:
    out = bytearray()
    i, n = 0, len(data)
    if n == 0:
        raise CobsError("empty COBS block")
    while i < n:
        code = data[i]
        if code == 0:
            raise CobsError(f"zero byte inside COBS data at {i}")
        end = i + code
        if end > n:
            raise CobsError(f"COBS code at {i} points past the end ({end} > {n})")
        chunk = data[i + 1 : end]
        if 0 in chunk:
            raise CobsError("zero byte inside COBS data")
        out += chunk
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes = b""
    version: int = PROTOCOL_VERSION


class FrameError(ValueError):
    """A frame that cannot be accepted; ``code`` is the ErrorCode a receiver reports."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code = code


def build_raw(msg_type: int, seq: int, payload: bytes = b"", version: int = PROTOCOL_VERSION) -> bytes:
    """Header + payload + CRC (the ISO-TP message on CAN; COBS-encode it for a byte stream)."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the maximum {MAX_PAYLOAD}")
    body = _HEADER.pack(version & 0xFF, msg_type & 0xFF, seq & 0xFFFF, len(payload)) + bytes(payload)
    return body + struct.pack("<H", crc16(body))


def encode_frame(msg_type: int, seq: int, payload: bytes = b"", version: int = PROTOCOL_VERSION) -> bytes:
    """A complete serial frame: COBS(raw) + 0x00."""
    return cobs_encode(build_raw(msg_type, seq, payload, version)) + b"\x00"


def parse_raw(raw: bytes) -> Frame:
    """Check a raw frame (length, CRC) and split it; raises FrameError with the code to report."""
    if len(raw) < HEADER_SIZE + CRC_SIZE:
        raise FrameError(ErrorCode.BAD_LENGTH, f"frame of {len(raw)} bytes is shorter than header + CRC")
    if len(raw) > MAX_RAW_FRAME:
        raise FrameError(ErrorCode.OVERRUN, f"frame of {len(raw)} bytes exceeds {MAX_RAW_FRAME}")
    version, msg_type, seq, length = _HEADER.unpack_from(raw, 0)
    (crc,) = struct.unpack_from("<H", raw, len(raw) - CRC_SIZE)
    if crc16(raw[:-CRC_SIZE]) != crc:
        raise FrameError(ErrorCode.BAD_CRC, "frame CRC mismatch")
    if length != len(raw) - HEADER_SIZE - CRC_SIZE:
        raise FrameError(ErrorCode.BAD_LENGTH, f"length field {length} but {len(raw) - 8} payload bytes")
    return Frame(msg_type, seq, bytes(raw[HEADER_SIZE:-CRC_SIZE]), version)


@dataclass
class Deframer:
    """Byte-stream receiver: feed arbitrary bytes, get complete frames and counted errors.

    Mirrors the firmware's receiver: a frame ends at 0x00; anything longer than the maximum encoded
    frame is dropped up to the next 0x00 (an overrun); empty frames (0x00 0x00) are ignored.
    """

    buf: bytearray = field(default_factory=bytearray)
    overflow: bool = False
    errors: dict[str, int] = field(default_factory=lambda: {c.name: 0 for c in ErrorCode})

    def feed(self, data: bytes) -> list[Frame | FrameError]:
        out: list[Frame | FrameError] = []
        for b in data:
            if b != DELIMITER:
                if len(self.buf) < MAX_ENCODED_FRAME:
                    self.buf.append(b)
                else:
                    self.overflow = True
                continue
            if self.overflow:
                out.append(FrameError(ErrorCode.OVERRUN, "frame longer than the maximum frame size"))
            elif self.buf:
                out.append(self._decode(bytes(self.buf)))
            self.buf.clear()
            self.overflow = False
        for item in out:
            if isinstance(item, FrameError):
                self.errors[item.code.name] += 1
        return out

    @staticmethod
    def _decode(encoded: bytes) -> Frame | FrameError:
        try:
            raw = cobs_decode(encoded)
        except CobsError as exc:
            return FrameError(ErrorCode.BAD_FRAME, str(exc))
        try:
            return parse_raw(raw)
        except FrameError as exc:
            return exc


# ---------------------------------------------------------------------------------------------
# Payloads
# ---------------------------------------------------------------------------------------------
def _cstr(b: bytes) -> str:
    return b.split(b"\x00", 1)[0].decode("ascii", "replace")


@dataclass(frozen=True)
class HalfShape:
    n_features: int
    n_outputs: int
    k: int
    n_prototypes: int
    dims: tuple[int, ...]  # layer widths, input first (MLP); empty for NNS

    def to_json(self) -> dict:
        return {
            "n_features": self.n_features,
            "n_outputs": self.n_outputs,
            "k": self.k,
            "n_prototypes": self.n_prototypes,
            "dims": list(self.dims),
        }


@dataclass(frozen=True)
class Field:
    """One field of a binary payload: its name, ``struct`` code, byte offset and size."""

    name: str
    code: str
    offset: int
    size: int


def layout(fields: tuple[tuple[str, str], ...]) -> tuple[struct.Struct, dict[str, Field]]:
    """The little-endian ``struct`` and the per-field offsets and sizes of a (name, code) field list.

    ``offset[i] = calcsize("<" + code[0] + ... + code[i-1])`` (``<``: no padding), so the table is
    the only definition of the layout; ``python3 -m sparsepose.codegen.scheme`` writes the same
    offsets into the firmware's ``sp_scheme.h`` (``SP_INFO_OFF_<NAME>``, ``SP_INFO_LEN_<NAME>``)."""
    out: dict[str, Field] = {}
    offset = 0
    for name, code in fields:
        size = struct.calcsize("<" + code)
        out[name] = Field(name, code, offset, size)
        offset += size
    return struct.Struct("<" + "".join(code for _, code in fields)), out


INFO_MAX_DIMS = 8  # layer widths per half, input first (MLP)
INFO_SEGMENT_SLOTS = 24  # sensor segment indices, unused ones 0xFF

#: The shape of one half inside INFO (docs/protocol.md 3.1).
INFO_HALF_FIELDS: tuple[tuple[str, str], ...] = (
    ("n_features", "B"),
    ("n_outputs", "B"),
    ("n_dims", "B"),
    ("k", "B"),
    ("n_prototypes", "H"),
    ("dims", f"{INFO_MAX_DIMS}H"),
)
_HALF, INFO_HALF_LAYOUT = layout(INFO_HALF_FIELDS)

#: The INFO payload, in wire order (docs/protocol.md 3.1).
INFO_FIELDS: tuple[tuple[str, str], ...] = (
    ("protocol_version", "B"),
    ("flags", "B"),
    ("max_payload", "H"),
    ("cpu_hz", "I"),
    ("firmware_version", "16s"),
    ("build_target", "16s"),
    ("model_hash", "32s"),
    ("kind", "B"),
    ("q_frac_bits", "B"),
    ("n_sensors", "B"),
    ("pelvis_inclination", "B"),
    ("cycle_unit", "B"),
    ("reserved", "B"),
    ("sensor_segments", f"{INFO_SEGMENT_SLOTS}s"),
    ("config_name", "16s"),
    ("upper", f"{_HALF.size}s"),
    ("lower", f"{_HALF.size}s"),
)
_INFO, INFO_LAYOUT = layout(INFO_FIELDS)
INFO_SIZE = _INFO.size  # 162
#: INFO ``flags`` bit 0: the device implements model updates (docs/protocol.md 3.12); a host sends
#: no MODEL_* request to a device without it (the version rule)
INFO_FLAG_MODEL_UPDATE = 0x01


@dataclass(frozen=True)
class DeviceInfo:
    protocol_version: int
    max_payload: int
    firmware_version: str
    build_target: str
    model_hash: str  # 64 hex digits
    kind: str
    q_frac_bits: int
    pelvis_inclination: bool
    cycle_unit: str
    cpu_hz: int
    sensor_segments: tuple[str, ...]
    config_name: str
    halves: dict[str, HalfShape]
    flags: int = 0

    def to_json(self) -> dict:
        return {
            "protocol_version": self.protocol_version,
            "max_payload": self.max_payload,
            "firmware_version": self.firmware_version,
            "build_target": self.build_target,
            "model_hash": self.model_hash,
            "kind": self.kind,
            "q_frac_bits": self.q_frac_bits,
            "pelvis_inclination": self.pelvis_inclination,
            "cycle_unit": self.cycle_unit,
            "cpu_hz": self.cpu_hz,
            "sensor_config": self.config_name,
            "sensor_segments": list(self.sensor_segments),
            "halves": {k: v.to_json() for k, v in self.halves.items()},
        }

    @property
    def n_sensors(self) -> int:
        return len(self.sensor_segments)

    @property
    def model_update(self) -> bool:
        """INFO flags bit 0: the device takes MODEL_* requests (docs/protocol.md 3.12)."""
        return bool(self.flags & INFO_FLAG_MODEL_UPDATE)


def pack_info(info: DeviceInfo) -> bytes:
    """Build an INFO payload (the firmware does this in C; used by tests and the spec example)."""
    kinds = {v: k for k, v in KIND_NAMES.items()}
    units = {v: k for k, v in CYCLE_UNITS.items()}
    idx = [SEGMENTS.index(s) for s in info.sensor_segments]
    halves = {}
    for half in ("upper", "lower"):
        h = info.halves[half]
        dims = list(h.dims) + [0] * (INFO_MAX_DIMS - len(h.dims))
        halves[half] = _HALF.pack(h.n_features, h.n_outputs, len(h.dims), h.k, h.n_prototypes, *dims)
    values = {
        "protocol_version": info.protocol_version,
        "flags": info.flags,
        "max_payload": info.max_payload,
        "cpu_hz": info.cpu_hz,
        "firmware_version": info.firmware_version.encode()[:16],
        "build_target": info.build_target.encode()[:16],
        "model_hash": bytes.fromhex(info.model_hash),
        "kind": kinds[info.kind],
        "q_frac_bits": info.q_frac_bits,
        "n_sensors": len(idx),
        "pelvis_inclination": int(info.pelvis_inclination),
        "cycle_unit": units[info.cycle_unit],
        "reserved": 0,
        "sensor_segments": bytes(idx + [0xFF] * (INFO_SEGMENT_SLOTS - len(idx))),
        "config_name": info.config_name.encode()[:16],
        **halves,
    }
    return _INFO.pack(*(values[name] for name, _ in INFO_FIELDS))


def unpack_info(payload: bytes) -> DeviceInfo:
    if len(payload) != INFO_SIZE:
        raise FrameError(ErrorCode.BAD_LENGTH, f"INFO payload of {len(payload)} bytes, expected {INFO_SIZE}")
    v = dict(zip((name for name, _ in INFO_FIELDS), _INFO.unpack(payload), strict=True))
    n_sensors, seg_idx = v["n_sensors"], v["sensor_segments"]
    if n_sensors > MAX_SENSORS or any(i >= NUM_SEGMENTS for i in seg_idx[:n_sensors]):
        raise FrameError(ErrorCode.BAD_LENGTH, "INFO names sensor segments that do not exist")
    halves = {}
    for half in ("upper", "lower"):
        nf, no, nd, k, npro, *dims = _HALF.unpack(v[half])
        halves[half] = HalfShape(nf, no, k, npro, tuple(dims[: min(nd, INFO_MAX_DIMS)]))
    kind, unit = v["kind"], v["cycle_unit"]
    return DeviceInfo(
        protocol_version=v["protocol_version"],
        max_payload=v["max_payload"],
        firmware_version=_cstr(v["firmware_version"]),
        build_target=_cstr(v["build_target"]),
        model_hash=v["model_hash"].hex(),
        kind=KIND_NAMES.get(kind, f"unknown({kind})"),
        q_frac_bits=v["q_frac_bits"],
        pelvis_inclination=bool(v["pelvis_inclination"]),
        cycle_unit=CYCLE_UNITS.get(unit, f"unknown({unit})"),
        cpu_hz=v["cpu_hz"],
        sensor_segments=tuple(SEGMENTS[i] for i in seg_idx[:n_sensors]),
        config_name=_cstr(v["config_name"]),
        halves=halves,
        flags=v["flags"],
    )


def pack_quats(q: np.ndarray) -> bytes:
    """(n, 4) int16 Q14 quaternions → little-endian bytes (w, x, y, z per quaternion)."""
    return np.ascontiguousarray(np.asarray(q, dtype="<i2")).tobytes()


def unpack_quats(b: bytes, n: int) -> np.ndarray:
    if len(b) != n * 8:
        raise FrameError(ErrorCode.BAD_LENGTH, f"{len(b)} bytes for {n} quaternions")
    return np.frombuffer(b, dtype="<i2").reshape(n, 4).astype(np.int16)


POSE_SIZE = 4 + POSE_SEGMENTS * 8  # cycles + pose
STREAM_POSE_SIZE = 4 + POSE_SIZE


@dataclass(frozen=True)
class Pose:
    cycles: int
    pose: np.ndarray  # (23, 4) int16 Q14
    frame_index: int | None = None


def unit_pose(pose_q14: np.ndarray) -> np.ndarray:
    """A device pose (int16 Q14 quaternions) as float unit quaternions (renormalised: Q14 rounding)."""
    q = np.asarray(pose_q14, dtype=np.float64) / Q_ONE
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)


def unpack_pose(payload: bytes) -> Pose:
    if len(payload) != POSE_SIZE:
        raise FrameError(ErrorCode.BAD_LENGTH, f"POSE payload of {len(payload)} bytes, expected {POSE_SIZE}")
    (cycles,) = struct.unpack_from("<I", payload, 0)
    return Pose(cycles, unpack_quats(payload[4:], POSE_SEGMENTS))


def unpack_stream_pose(payload: bytes) -> Pose:
    if len(payload) != STREAM_POSE_SIZE:
        raise FrameError(ErrorCode.BAD_LENGTH, f"STREAM_POSE of {len(payload)} bytes, expected {STREAM_POSE_SIZE}")
    index, cycles = struct.unpack_from("<II", payload, 0)
    return Pose(cycles, unpack_quats(payload[8:], POSE_SEGMENTS), index)


#: STREAM_START flags (docs/protocol.md 3.4): bit 0 raw-CAN mode, bit 1 the output smoother, bit 2
#: its second filter in series (only with bit 1)
STREAM_FLAG_RAW_CAN = 1
STREAM_FLAG_SMOOTH = 2
STREAM_FLAG_SMOOTH_SECOND = 4


def pack_stream_start(rate_hz: int, raw_can: bool = False, smooth: int = 0) -> bytes:
    """``smooth``: the output smoother's filters in series, 0 (off), 1 or 2 (``True`` is 1)."""
    stages = int(smooth)
    if not 0 <= stages <= SMOOTH_MAX_STAGES:
        raise SparseposeError(f"the stream smoother has 1..{SMOOTH_MAX_STAGES} stages (0: off), not {smooth}")
    flags = (STREAM_FLAG_RAW_CAN if raw_can else 0) | (STREAM_FLAG_SMOOTH if stages else 0)
    flags |= STREAM_FLAG_SMOOTH_SECOND if stages == 2 else 0
    return struct.pack("<HBB", rate_hz, flags, 0)


def pack_stream_frame(index: int, quats: np.ndarray) -> bytes:
    return struct.pack("<I", index & 0xFFFFFFFF) + pack_quats(quats)


_STREAM_STATS = struct.Struct("<IIIIII")
STREAM_STATS_FIELDS = ("received", "answered", "dropped", "out_of_order", "bad_input", "last_index")


def unpack_stream_stats(payload: bytes) -> dict[str, int]:
    if len(payload) != _STREAM_STATS.size:
        raise FrameError(ErrorCode.BAD_LENGTH, f"STREAM_STATS of {len(payload)} bytes")
    return dict(zip(STREAM_STATS_FIELDS, _STREAM_STATS.unpack(payload), strict=True))


_LINK_STATS = struct.Struct("<" + "I" * 12)
LINK_STATS_FIELDS = (
    "frames_ok",
    "crc_errors",
    "bad_frames",
    "bad_length",
    "unknown_type",
    "overruns",
    "wrong_version",
    "bad_input",
    "inferences",
    "resets",
    "isotp_errors",
    "slcan_errors",
)


def unpack_link_stats(payload: bytes) -> dict[str, int]:
    if len(payload) != _LINK_STATS.size:
        raise FrameError(ErrorCode.BAD_LENGTH, f"LINK_STATS of {len(payload)} bytes")
    return dict(zip(LINK_STATS_FIELDS, _LINK_STATS.unpack(payload), strict=True))


@dataclass(frozen=True)
class DeviceError:
    code: int
    request_type: int
    detail: int

    def describe(self) -> str:
        try:
            text = ERROR_TEXT[ErrorCode(self.code)]
            name = ErrorCode(self.code).name
        except ValueError:
            text, name = "unknown error code", str(self.code)
        try:
            req = MsgType(self.request_type).name
        except ValueError:
            req = f"0x{self.request_type:02x}"
        what = f"{name} ({text}) for {req}, detail {self.detail}"
        if self.code == ErrorCode.BAD_INPUT and self.request_type == MsgType.STREAM_START:
            what += f": {STREAM_START_ERROR_TEXT.get(self.detail, 'the stream parameters were refused')}"
        elif self.code == ErrorCode.BAD_INPUT and self.request_type in MODEL_REQUESTS:
            what += f": {MODEL_BAD_INPUT_TEXT.get(self.detail, 'the request fields were refused')}"
        elif self.code == ErrorCode.BAD_INPUT and self.detail in INFER_ERROR_TEXT:
            what += f": {INFER_ERROR_TEXT[self.detail]}"
        elif self.code == ErrorCode.BAD_LENGTH and self.request_type != 0:
            what += (
                f": the device expects a {self.detail}-byte payload for this type (or, when the header's "
                f"length field disagreed with the frame, {self.detail} bytes arrived)"
            )
        elif self.code == ErrorCode.WRONG_VERSION:
            what += f": the device speaks protocol version {self.detail}"
        elif self.code in UPDATE_ERROR_CODES or (
            self.code == ErrorCode.STORE_FAILED and self.request_type in MODEL_REQUESTS
        ):
            what += f": {update_error_text(self.code, self.detail)}"
        return what


def unpack_error(payload: bytes) -> DeviceError:
    if len(payload) != 4:
        raise FrameError(ErrorCode.BAD_LENGTH, f"ERROR payload of {len(payload)} bytes, expected 4")
    code, req, detail = struct.unpack("<BBh", payload)
    return DeviceError(code, req, detail)


def pack_error(code: int, request_type: int, detail: int = 0) -> bytes:
    return struct.pack("<BBh", code, request_type, detail)


# ---------------------------------------------------------------------------------------------
# Model update (docs/protocol.md 3.12)
# ---------------------------------------------------------------------------------------------
MODEL_REQUESTS = frozenset(
    {MsgType.MODEL_BEGIN, MsgType.MODEL_DATA, MsgType.MODEL_COMMIT, MsgType.MODEL_CONFIRM, MsgType.MODEL_SLOTS}
)
#: BAD_INPUT details of the MODEL_* requests' own fields (docs/protocol.md 3.12, SP_UPDATE_DETAIL_*)
MODEL_BAD_INPUT_TEXT = {101: "MODEL_SLOTS op is not 0..2", 102: "a reserved field of the request is not 0"}
IMAGE_HEADER_SIZE = 256  # codegen/image.py HEADER_SIZE: MODEL_BEGIN carries the whole header
MODEL_BEGIN_SIZE = 4 + IMAGE_HEADER_SIZE  # 260
MODEL_DATA_HEADER = 4  # u32 offset before the data
MODEL_HASH_SIZE = 32
#: the largest MODEL_DATA data part any port takes (MODEL_READY says the device's own)
MAX_CHUNK = MAX_PAYLOAD - MODEL_DATA_HEADER - 12  # 496


class SlotOp(enum.IntEnum):
    """The op byte of MODEL_SLOTS."""

    QUERY = 0
    FACTORY = 1
    ROLLBACK = 2


#: slot numbers of the slot table (active, fallback, READY's slot)
SLOT_NAMES = {0: "factory", 1: "A", 2: "B"}
SLOT_STATUS = {0: "empty", 1: "valid", 2: "invalid"}
SLOT_STATE = {0: "confirmed", 1: "trial"}
#: slot table ``flags`` bits
SLOTS_FLAG_STORE, SLOTS_FLAG_KEY, SLOTS_FLAG_ROLLED_BACK, SLOTS_FLAG_UPLOAD = 0x01, 0x02, 0x04, 0x08

MODEL_READY_FIELDS: tuple[tuple[str, str], ...] = (
    ("slot", "B"),
    ("reserved", "B"),
    ("max_chunk", "H"),
    ("payload_length", "I"),
)
_READY, MODEL_READY_LAYOUT = layout(MODEL_READY_FIELDS)
MODEL_ACK_FIELDS: tuple[tuple[str, str], ...] = (("next_offset", "I"), ("payload_length", "I"))
_ACK, MODEL_ACK_LAYOUT = layout(MODEL_ACK_FIELDS)
#: one 40-byte slot entry (factory, A, B)
SLOT_ENTRY_FIELDS: tuple[tuple[str, str], ...] = (
    ("status", "B"),
    ("kind", "B"),
    ("reserved", "H"),
    ("payload_length", "I"),
    ("model_hash", "32s"),
)
_ENTRY, SLOT_ENTRY_LAYOUT = layout(SLOT_ENTRY_FIELDS)
#: the slot table, reply of MODEL_COMMIT, MODEL_CONFIRM and MODEL_SLOTS (132 bytes)
SLOT_TABLE_FIELDS: tuple[tuple[str, str], ...] = (
    ("active", "B"),
    ("state", "B"),
    ("fallback", "B"),
    ("flags", "B"),
    ("confirm_ms_left", "I"),
    ("boot_count", "I"),
    ("factory", f"{_ENTRY.size}s"),
    ("slot_a", f"{_ENTRY.size}s"),
    ("slot_b", f"{_ENTRY.size}s"),
)
_SLOTS, SLOT_TABLE_LAYOUT = layout(SLOT_TABLE_FIELDS)
SLOT_TABLE_SIZE = _SLOTS.size  # 132
MODEL_READY_SIZE, MODEL_ACK_SIZE, SLOT_ENTRY_SIZE = _READY.size, _ACK.size, _ENTRY.size  # 8, 8, 40
MODEL_SLOTS_SIZE = struct.calcsize("<BBH")  # the MODEL_SLOTS request: u8 op, u8 0, u16 0


def _name(table: dict[int, str], value: int) -> str:
    return table.get(value, f"unknown({value})")


@dataclass(frozen=True)
class ModelReady:
    """MODEL_READY: the slot the upload goes to, the largest data part, the payload length."""

    slot: int
    max_chunk: int
    payload_length: int


@dataclass(frozen=True)
class ModelAck:
    """MODEL_ACK: payload bytes received so far (the next offset to send) of ``payload_length``."""

    next_offset: int
    payload_length: int


@dataclass(frozen=True)
class SlotEntry:
    """One model of the slot table: status, kind, payload length, model hash (64 hex digits)."""

    status: int
    kind: int
    payload_length: int
    model_hash: str

    @property
    def valid(self) -> bool:
        return self.status == 1

    def to_json(self) -> dict:
        return {
            "status": _name(SLOT_STATUS, self.status),
            "kind": KIND_NAMES.get(self.kind, f"unknown({self.kind})"),
            "payload_length": self.payload_length,
            "model_hash": self.model_hash,
        }


@dataclass(frozen=True)
class SlotTable:
    """MODEL_SLOTS' reply: which model is active, whether on trial, its fallback, the three models."""

    active: int
    state: int
    fallback: int
    flags: int
    confirm_ms_left: int
    boot_count: int
    entries: tuple[SlotEntry, SlotEntry, SlotEntry]  # factory, A, B

    @property
    def on_trial(self) -> bool:
        return self.state == 1

    @property
    def active_entry(self) -> SlotEntry:
        return self.entries[self.active] if self.active < len(self.entries) else self.entries[0]

    def to_json(self) -> dict:
        return {
            "active": _name(SLOT_NAMES, self.active),
            "state": _name(SLOT_STATE, self.state),
            "fallback": _name(SLOT_NAMES, self.fallback),
            "store": bool(self.flags & SLOTS_FLAG_STORE),
            "key": bool(self.flags & SLOTS_FLAG_KEY),
            "rolled_back": bool(self.flags & SLOTS_FLAG_ROLLED_BACK),
            "upload_open": bool(self.flags & SLOTS_FLAG_UPLOAD),
            "confirm_ms_left": self.confirm_ms_left,
            "boot_count": self.boot_count,
            "slots": {SLOT_NAMES[i]: e.to_json() for i, e in enumerate(self.entries)},
        }


def pack_model_begin(header: bytes, confirm_timeout_s: int = 0) -> bytes:
    """MODEL_BEGIN: ``u16 confirm_timeout_s`` (0: the device default), ``u16 0``, the image header."""
    if len(header) != IMAGE_HEADER_SIZE:
        raise ValueError(f"MODEL_BEGIN carries the {IMAGE_HEADER_SIZE}-byte image header, not {len(header)} bytes")
    if not 0 <= confirm_timeout_s <= 0xFFFF:
        raise ValueError(f"confirm timeout {confirm_timeout_s} s is not 0..65535")
    return struct.pack("<HH", confirm_timeout_s, 0) + bytes(header)


def pack_model_data(offset: int, data: bytes) -> bytes:
    """MODEL_DATA: ``u32 offset`` into the payload (image byte ``256 + offset``), then the data."""
    if not 1 <= len(data) <= MAX_PAYLOAD - MODEL_DATA_HEADER:
        raise ValueError(f"MODEL_DATA of {len(data)} bytes")
    return struct.pack("<I", offset & 0xFFFFFFFF) + bytes(data)


def pack_model_confirm(model_hash: bytes) -> bytes:
    """MODEL_CONFIRM: the 32-byte hash of the model on trial."""
    if len(model_hash) != MODEL_HASH_SIZE:
        raise ValueError(f"MODEL_CONFIRM carries a {MODEL_HASH_SIZE}-byte hash, not {len(model_hash)} bytes")
    return bytes(model_hash)


def pack_model_slots(op: SlotOp | int) -> bytes:
    """MODEL_SLOTS: ``u8 op, u8 0, u16 0``."""
    return struct.pack("<BBH", int(op), 0, 0)  # MODEL_SLOTS_SIZE bytes


def unpack_model_ready(payload: bytes) -> ModelReady:
    if len(payload) != _READY.size:
        raise FrameError(ErrorCode.BAD_LENGTH, f"MODEL_READY of {len(payload)} bytes, expected {_READY.size}")
    slot, reserved, max_chunk, length = _READY.unpack(payload)
    if slot not in (1, 2) or reserved != 0 or not 1 <= max_chunk <= MAX_PAYLOAD - MODEL_DATA_HEADER:
        raise FrameError(ErrorCode.BAD_LENGTH, f"MODEL_READY names slot {slot}, max_chunk {max_chunk}")
    return ModelReady(slot, max_chunk, length)


def pack_model_ready(ready: ModelReady) -> bytes:
    return _READY.pack(ready.slot, 0, ready.max_chunk, ready.payload_length)


def unpack_model_ack(payload: bytes) -> ModelAck:
    if len(payload) != _ACK.size:
        raise FrameError(ErrorCode.BAD_LENGTH, f"MODEL_ACK of {len(payload)} bytes, expected {_ACK.size}")
    next_offset, length = _ACK.unpack(payload)
    if next_offset > length:
        raise FrameError(ErrorCode.BAD_LENGTH, f"MODEL_ACK at offset {next_offset} past the payload of {length}")
    return ModelAck(next_offset, length)


def pack_model_ack(ack: ModelAck) -> bytes:
    return _ACK.pack(ack.next_offset, ack.payload_length)


def unpack_slot_table(payload: bytes) -> SlotTable:
    """The slot table; values outside the spec's ranges are a malformed reply (FrameError)."""
    if len(payload) != SLOT_TABLE_SIZE:
        raise FrameError(ErrorCode.BAD_LENGTH, f"slot table of {len(payload)} bytes, expected {SLOT_TABLE_SIZE}")
    v = dict(zip((name for name, _ in SLOT_TABLE_FIELDS), _SLOTS.unpack(payload), strict=True))
    entries = []
    for name in ("factory", "slot_a", "slot_b"):
        status, kind, reserved, length, digest = _ENTRY.unpack(v[name])
        if status not in SLOT_STATUS or reserved != 0:
            raise FrameError(ErrorCode.BAD_LENGTH, f"slot table entry {name}: status {status}, reserved {reserved}")
        entries.append(SlotEntry(status, kind, length, digest.hex()))
    if v["active"] not in SLOT_NAMES or v["fallback"] not in SLOT_NAMES or v["state"] not in SLOT_STATE:
        raise FrameError(
            ErrorCode.BAD_LENGTH,
            f"slot table names active {v['active']}, state {v['state']}, fallback {v['fallback']}",
        )
    return SlotTable(
        v["active"],
        v["state"],
        v["fallback"],
        v["flags"],
        v["confirm_ms_left"],
        v["boot_count"],
        (entries[0], entries[1], entries[2]),
    )


def pack_slot_table(t: SlotTable) -> bytes:
    """The slot table's bytes (the firmware builds it in C; used by tests)."""
    ents = [_ENTRY.pack(e.status, e.kind, 0, e.payload_length, bytes.fromhex(e.model_hash)) for e in t.entries]
    return _SLOTS.pack(t.active, t.state, t.fallback, t.flags, t.confirm_ms_left, t.boot_count, *ents)
