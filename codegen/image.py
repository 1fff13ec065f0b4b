"""The binary model image (``model.img``): the data of the generated headers behind a signed header.

A hub updates its model over the link by receiving one image into a flash slot (docs/hub.md). The
image carries the same integers codegen writes into ``sp_mlp.h`` / ``sp_nns.h`` — interleaved
int8 weights, biases, requantisation multipliers and shifts, prototypes, reference quaternions,
segment tables, the arccos table — as aligned sections the firmware can point its model
descriptor (``sp_model_desc``, firmware/include/sp_types.h) straight into, plus self-test vectors:
inputs and the golden model's expected poses (:func:`sparsepose.codegen.golden.infer`) that the
device runs before it makes the slot pending.

Layout (little-endian; ``HEADER_SIZE`` bytes of header, then the payload):

====== ==== =====================================================================================
offset size field
====== ==== =====================================================================================
0      4    magic ``b"SPMI"``
4      2    image format version (``FORMAT_VERSION``)
6      2    header size (``HEADER_SIZE``; the payload starts there, 8-byte aligned)
8      1    model kind (``MODEL_KIND_IDS``: 0 MLP, 1 NNS, 2 MLP + NNS)
9      1    firmware ABI version (``ABI_VERSION``: the descriptor layout of sp_types.h and the
            integer scheme of sparsepose/core/quantisation.py the payload is written for)
10     2    flags (bit 0: signed)
12     16   core the payload's kernels target (``"cortex-m4"``, ``"any"``), NUL-padded
28     16   board (``""`` = any board with that core), NUL-padded
44     4    payload length in bytes
48     2    number of sections
50     2    number of self-test vectors
52     4    reserved (0)
56     32   the model's SHA-256 content hash (its identity: INFO, ``.spz``)
88     64   SHA-512 of the payload (the integrity check; the device's Ed25519 library brings SHA-512)
152    64   Ed25519 signature over bytes 0..151 (zeros when unsigned); the signed bytes hold the
            payload digest, so the signature covers every byte of the image
216    40   reserved (0), to ``HEADER_SIZE`` = 256
====== ==== =====================================================================================

A section is ``u16 tag, u16 half (0 upper, 1 lower, 0xFFFF model-wide), u32 length`` then the data,
zero-padded to 8 bytes. Arrays keep the C element types of the headers, so a section's data is the
C array's bytes.

A model with motion features (an NNS, :mod:`sparsepose.core.motion`) has a ``T_MOTION`` section
after ``T_WORKSPACE`` (Δ in µs) and its halves' ``n_motion`` in the byte of ``T_HALF`` that is 0
otherwise; ``T_PROTO_IN`` then holds n_features + n_motion quaternions per prototype. The image of
a model without motion is unchanged (same format version): a loader from before motion refuses a
motion image (unknown tag, non-zero byte) with IMAGE_SECTIONS.

A combination (kind 2, ``mlp+nns``: :mod:`sparsepose.core.combine`) has a ``T_COMBINE`` section
after ``T_WORKSPACE`` (and ``T_MOTION``): ``u16 alpha_q14`` (0..16384), 6 reserved bytes (0); each
half carries both members: ``T_HALF`` with ``n_layers`` > 0 and ``n_protos`` > 0, the ``T_LAYER``
groups (the MLP reads the n_features orientation features), then ``T_PROTO_IN``/``T_PROTO_OUT``; and
the model-wide ``T_ANGLE_TABLE``. Images of the other kinds are unchanged; a loader from before the
combination refuses kind 2 with IMAGE_KIND.
"""

from __future__ import annotations

import hashlib
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import MODEL_KIND_IDS

from . import golden
from .codegen import hash_bytes, interleave_weights, pad4, padded_requant, workspace_sizes
from .golden import IntegerHalf, IntegerModel

MAGIC = b"SPMI"
FORMAT_VERSION = 1
ABI_VERSION = 1
HEADER_SIZE = 256
SIGNED_LEN = 152  # bytes 0..151 are signed
SIG_OFFSET, SIG_LEN = 152, 64
FLAG_SIGNED = 1
IMAGE_NAME = "model.img"
SELFTEST_VECTORS = 4
ANY_HALF = 0xFFFF

_HEADER = struct.Struct("<4sHHBBH16s16sIHHI32s64s")
assert _HEADER.size == SIGNED_LEN

# section tags
T_MODEL = 1  # u8 n_sensors, u8 pelvis_inclination, u16 k_max, then config (NUL-terminated)
T_SENSOR_SEGMENTS = 2  # u8[n_sensors]
T_WORKSPACE = 3  # u32 act_len, max_inputs, max_outputs, k_max, max_protos, hist_len
T_HALF = 4  # u8 n_inputs, n_features, inclination, n_outputs, n_layers, n_motion; u16 n_protos, k
T_INPUT_SENSORS, T_INPUT_SEGMENTS, T_OUTPUT_SEGMENTS = 5, 6, 7  # u8[]
T_INPUT_REF, T_OUTPUT_REF = 8, 9  # int16[][4]
T_LAYER = 10  # u16 n_in, n_out, in_pad, out_pad; u8 hidden, min_shift, pad[2]; per layer, in order
T_WEIGHT, T_BIAS, T_MULT, T_SHIFT = 11, 12, 13, 14  # int8 interleaved, int32, int32, uint8
T_PROTO_IN, T_PROTO_OUT = 15, 16  # int16
T_ANGLE_TABLE = 17  # uint16
T_SELFTEST_IN, T_SELFTEST_OUT = 18, 19  # int16 (N, n_sensors, 4), int16 (N, 23, 4)
T_MOTION = 20  # u32 delta_us, u8 frame (0: sensor), 3 reserved bytes (0); models with motion only
T_COMBINE = 21  # u16 alpha_q14 (0..16384), 6 reserved bytes (0); mlp+nns models only


@dataclass(frozen=True)
class Section:
    tag: int
    half: int
    data: bytes


@dataclass(frozen=True)
class ImageHeader:
    version: int
    header_size: int
    kind: int
    abi: int
    flags: int
    core: str
    board: str
    payload_len: int
    n_sections: int
    n_selftest: int
    model_hash: bytes
    payload_sha512: bytes
    signature: bytes

    @property
    def signed(self) -> bool:
        return bool(self.flags & FLAG_SIGNED)


def _arr(a: np.ndarray, dtype: str) -> bytes:
    return np.ascontiguousarray(np.asarray(a), dtype=np.dtype(dtype).newbyteorder("<")).tobytes()


def selftest_inputs(im: IntegerModel, n: int = SELFTEST_VECTORS) -> np.ndarray:
    """``n`` valid sensor inputs (int16 Q14, unit quaternions), seeded by the model hash."""
    rng = np.random.default_rng(int.from_bytes(hash_bytes(im.content_hash)[:8], "little"))
    out: list[np.ndarray] = []
    while len(out) < n:
        q = rng.normal(size=(len(im.sensor_segments), 4))
        s = golden.sensors_from_world(im, q[None])
        if int(golden.validate(s.astype(np.int64))[0]) == golden.SP_OK:
            out.append(s[0])
    return np.stack(out).astype(np.int16)


def _half_sections(i: int, h: IntegerHalf) -> Iterator[Section]:
    n_protos = int(h.proto_in.shape[0]) if h.proto_in is not None else 0
    yield Section(
        T_HALF,
        i,
        struct.pack(
            "<6BHH",
            len(h.input_sensors),
            h.n_features,
            int(h.inclination),
            h.n_outputs,
            len(h.layers),
            h.n_motion,
            n_protos,
            h.k,
        ),
    )
    yield Section(T_INPUT_SENSORS, i, bytes(h.input_sensors))
    yield Section(T_INPUT_SEGMENTS, i, bytes(h.input_segments))
    yield Section(T_OUTPUT_SEGMENTS, i, bytes(h.output_segments))
    yield Section(T_INPUT_REF, i, _arr(h.input_ref, "i2"))
    yield Section(T_OUTPUT_REF, i, _arr(h.output_ref, "i2"))
    for layer in h.layers:  # the same padding as the C headers
        n_out, n_in = layer.shape
        op = pad4(n_out)
        bias, mult, shift = padded_requant(layer)
        yield Section(
            T_LAYER, i, struct.pack("<4H4B", n_in, n_out, pad4(n_in), op, int(layer.hidden), int(shift.min()), 0, 0)
        )
        yield Section(T_WEIGHT, i, _arr(interleave_weights(layer.weight), "i1"))
        yield Section(T_BIAS, i, _arr(bias, "i4"))
        yield Section(T_MULT, i, _arr(mult, "i4"))
        yield Section(T_SHIFT, i, _arr(shift, "u1"))
    if h.proto_in is not None and h.proto_out is not None:
        yield Section(T_PROTO_IN, i, _arr(h.proto_in.reshape(-1), "i2"))
        yield Section(T_PROTO_OUT, i, _arr(h.proto_out.reshape(-1), "i2"))


def sections(im: IntegerModel, n_selftest: int = SELFTEST_VECTORS) -> list[Section]:
    """The payload's sections for ``im``, self-test vectors from the golden model last."""
    ws = workspace_sizes(im)
    out = [
        Section(
            T_MODEL,
            ANY_HALF,
            struct.pack("<BBH", len(im.sensor_segments), int(im.pelvis_inclination), im.k_max)
            + im.config.encode()
            + b"\0",
        ),
        Section(T_SENSOR_SEGMENTS, ANY_HALF, bytes(im.sensor_segments)),
        Section(
            T_WORKSPACE,
            ANY_HALF,
            struct.pack(
                "<6I", ws["act_len"], ws["max_inputs"], ws["max_outputs"], ws["k_max"], ws["max_protos"], ws["hist_len"]
            ),
        ),
    ]
    if im.motion_delta_us:
        out.append(Section(T_MOTION, ANY_HALF, struct.pack("<IB3x", im.motion_delta_us, 0)))
    if im.kind == golden.COMBINED:
        out.append(Section(T_COMBINE, ANY_HALF, struct.pack("<H6x", im.alpha_q14)))
    for i, h in enumerate(im.halves):
        out.extend(_half_sections(i, h))
    if im.kind != "mlp":
        out.append(Section(T_ANGLE_TABLE, ANY_HALF, _arr(golden.ANGLE_TABLE, "u2")))
    inputs = selftest_inputs(im, n_selftest)
    poses = golden.infer(im, inputs.astype(np.int64))
    out.append(Section(T_SELFTEST_IN, ANY_HALF, _arr(inputs, "i2")))
    out.append(Section(T_SELFTEST_OUT, ANY_HALF, _arr(poses, "i2")))
    return out


def pack_sections(secs: list[Section]) -> bytes:
    parts = []
    for s in secs:
        pad = (-len(s.data)) % 8
        parts.append(struct.pack("<HHI", s.tag, s.half, len(s.data)) + s.data + b"\0" * pad)
    return b"".join(parts)


def _signed_bytes(h: ImageHeader) -> bytes:
    return _HEADER.pack(
        MAGIC,
        h.version,
        h.header_size,
        h.kind,
        h.abi,
        h.flags,
        h.core.encode().ljust(16, b"\0"),
        h.board.encode().ljust(16, b"\0"),
        h.payload_len,
        h.n_sections,
        h.n_selftest,
        0,
        h.model_hash,
        h.payload_sha512,
    )


def build_image(
    im: IntegerModel,
    core: str = "any",
    board: str = "",
    private_key: object | None = None,
    n_selftest: int = SELFTEST_VECTORS,
) -> bytes:
    """The image bytes of ``im``; signed with ``private_key`` (an Ed25519 private key of the
    ``cryptography`` package, :mod:`sparsepose.core.keys`) when given."""
    if len(core.encode()) > 15 or len(board.encode()) > 15:
        raise SparseposeError("image core and board names are at most 15 bytes")
    secs = sections(im, n_selftest)
    payload = pack_sections(secs)
    h = ImageHeader(
        FORMAT_VERSION,
        HEADER_SIZE,
        MODEL_KIND_IDS[im.kind],
        ABI_VERSION,
        FLAG_SIGNED if private_key is not None else 0,
        core,
        board,
        len(payload),
        len(secs),
        n_selftest,
        hash_bytes(im.content_hash),
        hashlib.sha512(payload).digest(),
        b"\0" * SIG_LEN,
    )
    signed = _signed_bytes(h)
    sig = private_key.sign(signed) if private_key is not None else b"\0" * SIG_LEN  # type: ignore[attr-defined]
    header = signed + sig
    return header + b"\0" * (HEADER_SIZE - len(header)) + payload


def parse_header(data: bytes) -> ImageHeader:
    """The header of an image, refusing what is not one (``SparseposeError`` naming the field)."""
    if len(data) < HEADER_SIZE:
        raise SparseposeError(f"model image is {len(data)} bytes, shorter than its {HEADER_SIZE}-byte header")
    f = _HEADER.unpack_from(data)
    if f[0] != MAGIC:
        raise SparseposeError(f"not a sparsepose model image (magic {f[0]!r}, expected {MAGIC!r})")
    h = ImageHeader(
        f[1],
        f[2],
        f[3],
        f[4],
        f[5],
        f[6].rstrip(b"\0").decode(errors="replace"),
        f[7].rstrip(b"\0").decode(errors="replace"),
        f[8],
        f[9],
        f[10],
        f[12],
        f[13],
        bytes(data[SIG_OFFSET : SIG_OFFSET + SIG_LEN]),
    )
    if h.version != FORMAT_VERSION or h.header_size != HEADER_SIZE:
        raise SparseposeError(
            f"model image format version {h.version} / header size {h.header_size}; "
            f"this tool reads version {FORMAT_VERSION} with a {HEADER_SIZE}-byte header"
        )
    return h


def verify_image(data: bytes, public_key: object | None = None) -> ImageHeader:
    """Check length, payload digest and (with ``public_key``) the Ed25519 signature, as the device
    does; raises ``SparseposeError`` naming the first failure."""
    h = parse_header(data)
    if len(data) != HEADER_SIZE + h.payload_len:
        raise SparseposeError(f"model image is {len(data)} bytes; its header says {HEADER_SIZE + h.payload_len}")
    if hashlib.sha512(data[HEADER_SIZE:]).digest() != h.payload_sha512:
        raise SparseposeError("model image payload does not match its SHA-512 digest")
    if public_key is not None:
        from cryptography.exceptions import InvalidSignature

        if not h.signed:
            raise SparseposeError("model image is not signed")
        try:
            public_key.verify(h.signature, bytes(data[:SIGNED_LEN]))  # type: ignore[attr-defined]
        except InvalidSignature:
            raise SparseposeError("model image signature does not verify with this public key") from None
    return h


def read_sections(data: bytes) -> list[Section]:
    """The payload's sections (after :func:`verify_image`)."""
    h = parse_header(data)
    out, pos, end = [], HEADER_SIZE, HEADER_SIZE + h.payload_len
    for _ in range(h.n_sections):
        if pos + 8 > end:
            raise SparseposeError(f"model image section table ends early at byte {pos}")
        tag, half, length = struct.unpack_from("<HHI", data, pos)
        if pos + 8 + length > end:
            raise SparseposeError(f"model image section {tag} at byte {pos} runs past the payload")
        out.append(Section(tag, half, bytes(data[pos + 8 : pos + 8 + length])))
        pos += 8 + length + (-length) % 8
    return out


def write_image(
    im: IntegerModel,
    out_dir: str | Path,
    private_key: object | None = None,
    core: str = "any",
    board: str = "",
    overwrite: bool = False,
) -> Path:
    """``out_dir/model.img`` (atomically; refuses to overwrite unless ``overwrite``)."""
    from sparsepose.core.fileio import atomic_path

    path = Path(out_dir) / IMAGE_NAME
    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_bytes(build_image(im, core=core, board=board, private_key=private_key))
    return path


def write_model_image(
    model,
    out_dir: str | Path,
    key: str | Path | None = None,
    k_max: int = golden.K_MAX_DEFAULT,
    overwrite: bool = False,
) -> Path:
    """``sparsepose codegen``'s ``model.img`` for a ``PoseModel``, signed with the private key file ``key``."""
    private = None
    if key is not None:
        from sparsepose.core.keys import load_private

        private = load_private(key)
    return write_image(golden.integer_model(model, k_max=k_max), out_dir, private_key=private, overwrite=overwrite)
