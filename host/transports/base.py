"""The one transport interface: send a raw frame, receive decoded frames, close.

A transport carries *raw frames* (docs/protocol.md section 1). The serial transport adds COBS
framing; the CAN transport sends each raw frame as one ISO-TP message; the in-process transport
feeds COBS bytes straight to the C device loaded as a library. Each backend is one subclass with a
``from_url`` constructor, registered by URL scheme in :mod:`sparsepose.host.transports.registry`.
"""

from __future__ import annotations

import abc
from collections import Counter
from dataclasses import dataclass

from ..protocol import Frame, FrameError


class LinkClosed(Exception):
    """The link went away (device exited, socket closed, pty hung up)."""


@dataclass(frozen=True)
class LinkOptions:
    """Settings a URL does not carry (command-line flags); each backend takes the ones it needs."""

    baudrate: int = 115200  # serial lines
    open_timeout: float = 5.0  # seconds to retry opening (a qemu socket or a pty may need a moment)
    can_bitrate: int = 500000
    can_tx_id: int | None = None  # ISO-TP id host -> device (None: the protocol default 0x6A0)
    can_rx_id: int | None = None  # ISO-TP id device -> host (None: 0x6A8)


class Transport(abc.ABC):
    """A link to one device (like python-can's BusABC, for whole protocol frames)."""

    url: str = ""

    @classmethod
    @abc.abstractmethod
    def from_url(cls, url: str, options: LinkOptions) -> Transport:
        """Open the link ``url`` names (its scheme is one this class is registered for)."""

    def __init__(self) -> None:
        #: decode problems seen on received data, by ErrorCode name (crc, COBS, length, ...)
        self.rx_errors: Counter[str] = Counter()

    @abc.abstractmethod
    def send(self, raw: bytes) -> None:
        """Send one raw frame (header + payload + CRC)."""

    @abc.abstractmethod
    def recv(self, timeout: float) -> list[Frame | FrameError]:
        """Frames (or decode errors) that arrived within ``timeout`` seconds; [] when none did.

        Returns as soon as at least one item is available. Raises :class:`LinkClosed`.
        """

    def send_bytes(self, data: bytes) -> None:  # noqa: B027 - optional: raw bytes for fault tests
        """Write bytes as they are (serial links only; used to inject garbage in tests)."""
        raise NotImplementedError(f"{type(self).__name__} cannot send raw bytes")

    def hint(self) -> str:
        """What to check on this link when the device does not answer (used in timeout errors)."""
        return ""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the link; idempotent."""

    def _count(self, items: list[Frame | FrameError]) -> list[Frame | FrameError]:
        for item in items:
            if isinstance(item, FrameError):
                self.rx_errors[item.code.name] += 1
        return items

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
