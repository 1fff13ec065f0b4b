"""CAN transport: raw frames as ISO-TP messages (can-isotp) over any python-can interface.

``slcan`` is what the emulated devices speak on their serial line (docs/protocol.md 5.2); on real
hardware any python-can interface name works (socketcan, pcan, kvaser, ...).
"""

from __future__ import annotations

import queue
import threading
import time

import can
import isotp

from sparsepose.core.errors import SparseposeError

from ..protocol import MAX_RAW_FRAME, Frame, FrameError, parse_raw
from .base import LinkClosed, LinkOptions, Transport
from .serial import set_nodelay

DEFAULT_TX_ID = 0x6A0  # host -> device
DEFAULT_RX_ID = 0x6A8  # device -> host
RAW_IN_BASE = 0x100
RAW_OUT_BASE = 0x120
RAW_STATUS_ID = 0x140
RAW_ERROR_ID = 0x141


class CanTransport(Transport):
    def __init__(
        self,
        interface: str,
        channel: str,
        bitrate: int = 500000,
        tx_id: int = DEFAULT_TX_ID,
        rx_id: int = DEFAULT_RX_ID,
        open_timeout: float = 5.0,
        fast_slcan: bool = True,
    ) -> None:
        """``fast_slcan``: for ``slcan``, read what is waiting (slcan.FastSlcanBus), not byte by byte."""
        super().__init__()
        for name, value in (("--can-tx-id", tx_id), ("--can-rx-id", rx_id)):
            if not 0 <= value <= 0x7FF:
                raise SparseposeError(f"{name} 0x{value:x} is not an 11-bit CAN identifier")
        self.url = f"can://{interface}/{channel}"
        self.tx_id, self.rx_id = tx_id, rx_id
        self.interface, self.channel = interface, channel
        kwargs: dict = {"bitrate": bitrate}
        if interface == "slcan":
            kwargs["sleep_after_open"] = 0
        deadline = time.monotonic() + open_timeout
        while True:
            try:
                if interface == "slcan" and fast_slcan:
                    from .slcan import FastSlcanBus

                    self.bus: can.BusABC = FastSlcanBus(channel=channel, **kwargs)
                else:
                    self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
                break
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                if time.monotonic() > deadline or isinstance(exc, ImportError):
                    raise SparseposeError(
                        f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
                    ) from exc
                time.sleep(0.05)
        # python-can's slcan opens a socket:// channel through pyserial, which leaves Nagle on.
        set_nodelay(getattr(self.bus, "serialPortOrig", None))
        self._raw: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self._isotp_errors: list[str] = []
        self._closed = threading.Event()
        self._bus_error: str | None = None
        self.notifier = can.Notifier(self.bus, [self._on_message], timeout=0.01)
        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=tx_id, rxid=rx_id)
        params = {
            "stmin": 0,
            "blocksize": 0,
            "max_frame_size": MAX_RAW_FRAME,
            "tx_padding": None,
            "rx_flowcontrol_timeout": 1000,
            "rx_consecutive_frame_timeout": 1000,
        }
        self.stack = isotp.NotifierBasedCanStack(
            self.bus, self.notifier, address=address, params=params, error_handler=self._on_isotp_error
        )
        self.stack.start()

    @classmethod
    def from_url(cls, url: str, options: LinkOptions) -> CanTransport:
        """``can://INTERFACE/CHANNEL``: any python-can interface; the channel may itself be a URL."""
        rest = url[len("can://") :]
        interface, _, channel = rest.partition("/")
        if not interface or not channel:
            raise SparseposeError(f"CAN URL {url!r} must be can://INTERFACE/CHANNEL (e.g. can://slcan//dev/pts/3)")
        return cls(
            interface,
            channel,
            bitrate=options.can_bitrate,
            tx_id=DEFAULT_TX_ID if options.can_tx_id is None else options.can_tx_id,
            rx_id=DEFAULT_RX_ID if options.can_rx_id is None else options.can_rx_id,
            open_timeout=options.open_timeout,
        )

    def _on_message(self, msg: can.Message) -> None:
        if RAW_OUT_BASE <= msg.arbitration_id <= RAW_ERROR_ID and not msg.is_extended_id:
            self._raw.put(msg)

    def _on_isotp_error(self, error: Exception) -> None:
        self._isotp_errors.append(f"{type(error).__name__}: {error}")
        self.rx_errors["ISOTP"] += 1

    def hint(self) -> str:
        return (
            f"ISO-TP identifiers: this host sends on 0x{self.tx_id:03X} and listens on 0x{self.rx_id:03X} "
            "(--can-tx-id/--can-rx-id); the device must receive on the first and send on the second."
        )

    @property
    def isotp_errors(self) -> list[str]:
        return list(self._isotp_errors)

    def send(self, raw: bytes) -> None:
        if self._closed.is_set():
            raise LinkClosed(f"{self.url} is closed")
        try:
            self.stack.send(raw)
        except Exception as exc:  # can-isotp raises plain exceptions for a full queue or a dead bus
            raise LinkClosed(f"ISO-TP send on {self.url} failed: {exc}") from exc

    def recv(self, timeout: float) -> list[Frame | FrameError]:
        try:
            data = self.stack.recv(block=True, timeout=max(0.0, timeout))
        except Exception as exc:
            raise LinkClosed(f"ISO-TP receive on {self.url} failed: {exc}") from exc
        if data is None:
            return []
        try:
            return [parse_raw(bytes(data))]
        except FrameError as exc:
            return self._count([exc])

    # -- raw streaming mode (docs/protocol.md 5.3) -------------------------------------------
    def send_can(self, arbitration_id: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            raise LinkClosed(f"CAN send on {self.url} failed: {exc}") from exc

    def recv_can(self, timeout: float) -> can.Message | None:
        try:
            return self._raw.get(timeout=max(0.0, timeout))
        except queue.Empty:
            return None

    def drain_can(self) -> None:
        while True:
            try:
                self._raw.get_nowait()
            except queue.Empty:
                return

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        for step in (self.stack.stop, self.notifier.stop, self.bus.shutdown):
            try:
                step()
            except Exception:  # noqa: BLE001 - best effort teardown of a possibly dead link
                pass
