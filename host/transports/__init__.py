"""Transports to a device, chosen by URL or flags (docs/protocol.md section 6).

* ``serial:///dev/pts/3``, ``/dev/ttyUSB0``, ``COM3``, ``socket://127.0.0.1:PORT``, ``loop://`` —
  COBS frames over pyserial;
* ``can://INTERFACE/CHANNEL`` (e.g. ``can://slcan/socket://127.0.0.1:5000``) or the flags
  ``--can-interface`` / ``--can-channel`` — ISO-TP over python-can.
"""

from __future__ import annotations

from .base import LinkClosed, Transport


def open_transport(url: str | None = None, *, can_interface: str | None = None, can_channel: str | None = None,
                   can_bitrate: int = 500000, can_tx_id: int | None = None, can_rx_id: int | None = None,
                   baudrate: int = 115200, open_timeout: float = 5.0) -> Transport:
    """Open the transport a URL (or the CAN flags) names."""
    from sparsepose.core.errors import SparseposeError

    if url and url.startswith("can://"):
        rest = url[len("can://"):]
        if "/" not in rest:
            raise SparseposeError(f"CAN URL {url!r} must be can://INTERFACE/CHANNEL")
        can_interface, can_channel = rest.split("/", 1)
    if can_interface or can_channel:
        if not can_interface or not can_channel:
            raise SparseposeError("CAN needs both --can-interface and --can-channel (or a can://IFACE/CHANNEL URL)")
        from .can import DEFAULT_RX_ID, DEFAULT_TX_ID, CanTransport

        return CanTransport(can_interface, can_channel, bitrate=can_bitrate,
                            tx_id=DEFAULT_TX_ID if can_tx_id is None else can_tx_id,
                            rx_id=DEFAULT_RX_ID if can_rx_id is None else can_rx_id, open_timeout=open_timeout)
    if not url:
        raise SparseposeError("no device URL given (e.g. socket://127.0.0.1:5000, /dev/pts/3, can://slcan/...)")
    from .serial import SerialTransport

    if url.startswith("serial://"):
        url = url[len("serial://"):]
    return SerialTransport(url, baudrate=baudrate, open_timeout=open_timeout)


__all__ = ["LinkClosed", "Transport", "open_transport"]
