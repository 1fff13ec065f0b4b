"""Model updates over the link (docs/protocol.md 3.12): one signed image into the inactive slot.

The steps, each a request of :class:`~sparsepose.host.client.DeviceClient`:

* :func:`begin`: MODEL_BEGIN with the image's 256-byte header; the device checks it and erases the
  slot it will write (a slow reply on a real MCU: at least :data:`SLOW_REPLY_S` seconds are given);
* :func:`send_data`: MODEL_DATA, ``offset`` into the payload; a repeat of data the device already
  has (the host lost an ACK and the client re-sent) is acknowledged again and not written, so the
  client's retries are safe here;
* :func:`commit`: the device checks length, SHA-512, signature, sections, workspace and self-test
  vectors, then runs the new model on trial (slow as well);
* :func:`confirm`: makes the trial permanent; :func:`slots` queries the table, switches to the
  factory model or ends a trial.

:func:`update` runs them all: INFO flags bit 0 first (an old device never sees a MODEL_* request,
the version rule), BEGIN → DATA in ``max_chunk`` pieces → COMMIT → INFO shows the new hash → the
caller's ``check`` (e.g. ``verify``) → CONFIRM. A refusal raises :class:`UpdateRefused` naming the
step and the device's reason; the model that was active keeps answering.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from sparsepose.core.errors import SparseposeError

from . import protocol as P
from .client import DeviceClient, DeviceRejected
from .transports.base import LinkClosed

#: seconds a host waits at least for MODEL_BEGIN (slot erase) and MODEL_COMMIT (SHA-512, Ed25519,
#: self-test): docs/protocol.md 3.12
SLOW_REPLY_S = 10.0


class UpdateRefused(SparseposeError):
    """The device answered a model-update request with an ERROR: ``step`` says which request."""

    def __init__(self, url: str, step: str, error: P.DeviceError) -> None:
        try:
            name = P.ErrorCode(error.code).name
        except ValueError:
            name = str(error.code)
        what = "the image" if step.startswith(("MODEL_BEGIN", "MODEL_DATA", "MODEL_COMMIT")) else "the request"
        super().__init__(
            f"{step}: the device at {url} refused {what}: {P.update_error_text(error.code, error.detail)} "
            f"(ERROR {name}, detail {error.detail}); the model that was active keeps answering"
        )
        self.step = step
        self.error = error


def _request(client: DeviceClient, step: str, msg: P.MsgType, payload: bytes, **kw) -> P.Frame:
    try:
        return client.request(msg, payload, **kw)
    except DeviceRejected as exc:
        raise UpdateRefused(client.url, step, exc.error) from None


def _slow(client: DeviceClient) -> float:
    return max(client.timeout, SLOW_REPLY_S)


def require_support(client: DeviceClient) -> P.DeviceInfo:
    """INFO, refusing a device without model-update support (flags bit 0 clear)."""
    info = client.hello()
    if not info.model_update:
        raise SparseposeError(
            f"the device at {client.url} ({info.build_target}, firmware {info.firmware_version}) has no model "
            f"update support (INFO flags bit 0 is clear): flash a firmware built with the model instead "
            f"(sparsepose flash --model MODEL.spz --board BOARD)"
        )
    return info


def begin(client: DeviceClient, header: bytes, confirm_timeout_s: int = 0) -> P.ModelReady:
    """MODEL_BEGIN: the device checks the header and erases the target slot; MODEL_READY."""
    frame = _request(
        client,
        "MODEL_BEGIN",
        P.MsgType.MODEL_BEGIN,
        P.pack_model_begin(header, confirm_timeout_s),
        timeout=_slow(client),
    )
    return client._decode(frame, P.unpack_model_ready, "MODEL_READY")


def send_data(client: DeviceClient, offset: int, data: bytes) -> P.ModelAck:
    """MODEL_DATA at ``offset`` in the payload; MODEL_ACK (the device's next offset)."""
    frame = _request(client, f"MODEL_DATA at offset {offset}", P.MsgType.MODEL_DATA, P.pack_model_data(offset, data))
    return client._decode(frame, P.unpack_model_ack, "MODEL_ACK")


def commit(client: DeviceClient) -> P.SlotTable:
    """MODEL_COMMIT: the device checks the image and runs it on trial; the slot table.

    Sent once (no retry): a second COMMIT after a lost reply would find the upload closed
    (NOT_UPDATING) although the first one succeeded; :func:`update` queries the table instead."""
    frame = _request(client, "MODEL_COMMIT", P.MsgType.MODEL_COMMIT, b"", timeout=_slow(client), retries=0)
    return client._decode(frame, P.unpack_slot_table, "slot table")


def confirm(client: DeviceClient, model_hash: str | bytes) -> P.SlotTable:
    """MODEL_CONFIRM with the trial's hash: the trial becomes permanent; the slot table.

    A confirm whose reply was lost and that the client re-sent is answered UPDATE_STATE 2 (no
    trial): when the table then shows that model active and confirmed, that is success."""
    digest = bytes.fromhex(model_hash) if isinstance(model_hash, str) else bytes(model_hash)
    try:
        frame = client.request(P.MsgType.MODEL_CONFIRM, P.pack_model_confirm(digest))
    except DeviceRejected as exc:
        if (exc.error.code, exc.error.detail) == (P.ErrorCode.UPDATE_STATE, 2):
            table = slots(client)
            if not table.on_trial and table.active_entry.model_hash == digest.hex():
                return table
        raise UpdateRefused(client.url, "MODEL_CONFIRM", exc.error) from None
    return client._decode(frame, P.unpack_slot_table, "slot table")


def slots(client: DeviceClient, op: P.SlotOp | int = P.SlotOp.QUERY) -> P.SlotTable:
    """MODEL_SLOTS ``op`` (QUERY, FACTORY, ROLLBACK); the slot table after it."""
    name = P.SlotOp(op).name if op in P.SlotOp._value2member_map_ else str(op)
    frame = _request(client, f"MODEL_SLOTS {name}", P.MsgType.MODEL_SLOTS, P.pack_model_slots(op))
    return client._decode(frame, P.unpack_slot_table, "slot table")


def _checked_ack(client: DeviceClient, offset: int, ack: P.ModelAck, length: int) -> int:
    """The next offset of a MODEL_ACK for data sent at ``offset``; an ACK that does not move forward
    within the payload is a device error."""
    if not offset < ack.next_offset <= length or ack.payload_length != length:
        raise SparseposeError(
            f"MODEL_DATA at offset {offset}: the device at {client.url} acknowledged offset {ack.next_offset} "
            f"of {ack.payload_length}, for a payload of {length}"
        )
    return ack.next_offset


def send_window(
    client: DeviceClient, payload: bytes | memoryview, offset: int, step: int, window: int
) -> tuple[int, int]:
    """Send up to ``window`` MODEL_DATA from ``offset`` before reading their ACKs; (frames sent, the
    device's next offset).

    One round trip per window instead of per chunk. The device takes them in order, so what it
    writes is what stop-and-wait writes; but a frame lost or damaged inside a window makes the
    following ones UPDATE_OFFSET, which abandons the upload: use it only on links that do not lose
    frames (the host build's pty and TCP links: the power-cut harness)."""
    pending: dict[int, int] = {}
    off = offset
    while len(pending) < window and off < len(payload):
        piece = bytes(payload[off : off + step])
        seq = client.next_seq()
        client._send(P.build_raw(P.MsgType.MODEL_DATA, seq, P.pack_model_data(off, piece)), P.MsgType.MODEL_DATA)
        pending[seq] = off
        off += len(piece)
    sent = len(pending)
    client.counters.requests += sent
    after = offset
    deadline = time.monotonic() + client.timeout * sent
    while pending:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise SparseposeError(
                f"no MODEL_ACK from the device at {client.url} for {len(pending)} of {sent} MODEL_DATA "
                f"(offsets from {min(pending.values())}) within {client.timeout * sent:g} s"
            )
        try:
            items = client.transport.recv(remaining)
        except LinkClosed as exc:
            raise SparseposeError(f"link to the device at {client.url} closed ({exc}) during MODEL_DATA") from exc
        for item in items:
            if isinstance(item, P.FrameError):
                client.counters.note_rx_error(item)
                continue
            if item.seq not in pending:
                client.counters.stale_replies += 1
                continue
            at = pending.pop(item.seq)
            if item.type == P.MsgType.ERROR:
                err = client._error_of(item, P.MsgType.MODEL_DATA)
                client.counters.note_device_error(err.code)
                raise UpdateRefused(client.url, f"MODEL_DATA at offset {at}", err)
            if item.type != P.MsgType.MODEL_ACK:
                raise SparseposeError(f"device at {client.url} answered MODEL_DATA with type 0x{item.type:02x}")
            client.counters.answered += 1
            ack = client._decode(item, P.unpack_model_ack, "MODEL_ACK")
            after = max(after, _checked_ack(client, at, ack, len(payload)))
    return sent, after


@dataclass
class UpdateResult:
    """What one update did and how long it took (``seconds``: BEGIN to COMMIT's reply)."""

    slot: str
    model_hash: str
    image_bytes: int
    chunks: int
    repeats: int
    seconds: float
    confirmed: bool
    table: P.SlotTable
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def bytes_per_s(self) -> float:
        return self.image_bytes / self.seconds if self.seconds > 0 else 0.0

    def to_json(self) -> dict:
        return {
            "slot": self.slot,
            "model_hash": self.model_hash,
            "image_bytes": self.image_bytes,
            "chunks": self.chunks,
            "repeats": self.repeats,
            "seconds": round(self.seconds, 4),
            "bytes_per_s": round(self.bytes_per_s, 1),
            "confirmed": self.confirmed,
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
            "slots": self.table.to_json(),
        }


def _header(image: bytes):
    """The image's header, after the host-side checks the device would make (length, SHA-512)."""
    from sparsepose.codegen.image import verify_image

    return verify_image(image)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, unit="B", unit_scale=True, desc="model update", file=sys.stderr, leave=False)


def _commit_or_query(client: DeviceClient, digest: str) -> P.SlotTable:
    """COMMIT; when its reply is lost, the slot table tells whether it took effect."""
    try:
        return commit(client)
    except UpdateRefused:
        raise
    except SparseposeError as exc:
        try:
            table = slots(client)
        except SparseposeError:
            raise exc from None
        if table.on_trial and table.active_entry.model_hash == digest:
            return table
        raise


def update(
    client: DeviceClient,
    image: bytes,
    *,
    confirm: bool = True,
    check: Callable[[DeviceClient], object] | None = None,
    confirm_timeout_s: int = 0,
    progress: bool = False,
    chunk: int | None = None,
    window: int = 1,
) -> UpdateResult:
    """Send ``image`` (a signed ``model.img``), check that the device runs it, then confirm it.

    ``check(client)`` runs while the model is on trial (e.g. ``verify``); when it raises, the trial
    is rolled back (MODEL_SLOTS ROLLBACK) and the error goes on. ``confirm=False`` leaves the model on
    trial: the device falls back by itself after ``confirm_timeout_s`` (0: its default, 30 s).
    ``chunk``: MODEL_DATA data size (default and at most the device's ``max_chunk``; any size is
    allowed, the device buffers partial flash write units itself). ``window`` > 1: that many
    MODEL_DATA in flight (:func:`send_window`; only on links that neither lose nor damage frames).
    """
    do_confirm = confirm
    h = _header(image)
    digest = h.model_hash.hex()
    payload = memoryview(image)[P.IMAGE_HEADER_SIZE :]
    require_support(client)
    client.ensure_idle()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    ready = begin(client, bytes(image[: P.IMAGE_HEADER_SIZE]), confirm_timeout_s)
    timings["begin"] = time.perf_counter() - t0
    if ready.payload_length != len(payload):
        raise SparseposeError(
            f"MODEL_BEGIN: the device at {client.url} expects {ready.payload_length} payload bytes, the image "
            f"has {len(payload)}"
        )
    step = ready.max_chunk if chunk is None else chunk
    if not 1 <= step <= ready.max_chunk:
        raise SparseposeError(
            f"MODEL_DATA chunk of {step} bytes: the device at {client.url} takes 1..{ready.max_chunk}"
        )
    bar = _progress(len(image), progress)
    offset = chunks = 0
    resent_before = client.counters.retries
    try:
        if bar is not None:
            bar.update(P.IMAGE_HEADER_SIZE)
        while offset < len(payload):
            if window > 1:
                sent, after = send_window(client, payload, offset, step, window)
                chunks += sent
            else:
                piece = bytes(payload[offset : offset + step])
                after = _checked_ack(client, offset, send_data(client, offset, piece), len(payload))
                chunks += 1
            if bar is not None:
                bar.update(after - offset)
            offset = after
    finally:
        if bar is not None:
            bar.close()
    timings["data"] = time.perf_counter() - t0 - timings["begin"]
    t1 = time.perf_counter()
    table = _commit_or_query(client, digest)
    timings["commit"] = time.perf_counter() - t1
    seconds = time.perf_counter() - t0
    if table.active_entry.model_hash != digest or not table.on_trial:
        raise SparseposeError(
            f"MODEL_COMMIT: the device at {client.url} answered, but runs {table.active_entry.model_hash[:16]} "
            f"({P.SLOT_STATE.get(table.state, table.state)}), not the new model {digest[:16]} on trial"
        )
    info = client.hello()
    if info.model_hash != digest:
        raise SparseposeError(
            f"after MODEL_COMMIT the device at {client.url} reports model {info.model_hash[:16]} in INFO, not the "
            f"new model {digest[:16]}"
        )
    if check is not None:
        try:
            check(client)
        except BaseException:
            try:
                slots(client, P.SlotOp.ROLLBACK)
            except SparseposeError as exc:
                print(f"note: rolling the trial back failed too: {exc}", file=sys.stderr)
            raise
    if do_confirm:
        t2 = time.perf_counter()
        table = confirm_model(client, digest)
        timings["confirm"] = time.perf_counter() - t2
        if table.on_trial or table.active_entry.model_hash != digest:
            raise SparseposeError(f"MODEL_CONFIRM: the device at {client.url} did not make {digest[:16]} permanent")
    return UpdateResult(
        slot=P.SLOT_NAMES[ready.slot],
        model_hash=digest,
        image_bytes=len(image),
        chunks=chunks,
        repeats=client.counters.retries - resent_before,
        seconds=seconds,
        confirmed=do_confirm,
        table=table,
        timings=timings,
    )


confirm_model = confirm  # update()'s keyword ``confirm`` shadows the function inside it


def describe_table(table: P.SlotTable) -> list[str]:
    """The slot table as text lines (``sparsepose device info``, ``flash --device``)."""
    j = table.to_json()
    state = j["state"] + (f", {table.confirm_ms_left} ms left to confirm" if table.on_trial else "")
    flags = [name for name in ("store", "key", "rolled_back", "upload_open") if j[name]]
    lines = [
        f"  slots: active {j['active']} ({state}), fallback {j['fallback']}, boot count {table.boot_count}, "
        f"flags {', '.join(flags) or 'none'}"
    ]
    for i, entry in enumerate(table.entries):
        name = P.SLOT_NAMES[i]
        mark = "*" if i == table.active else " "
        e = entry.to_json()
        what = f"{e['kind']}, {entry.payload_length} bytes, {entry.model_hash}" if entry.valid else e["status"]
        lines.append(f"   {mark} {name:<7} {what}")
    return lines
