"""Transports to a device, chosen by URL scheme (docs/protocol.md section 6; registry.py).

* ``serial:///dev/pts/3``, ``/dev/ttyUSB0``, ``COM3``, ``socket://127.0.0.1:PORT``, ``loop://`` —
  COBS frames over pyserial;
* ``can://INTERFACE/CHANNEL`` (e.g. ``can://slcan/socket://127.0.0.1:5000``) or the flags
  ``--can-interface`` / ``--can-channel`` — ISO-TP over python-can;
* ``inproc:///path/model.spz`` (or a codegen folder) — the C device built as a library and run in
  this process: no firmware process, no port.
"""

from __future__ import annotations

from .base import LinkClosed, LinkOptions, Transport
from .registry import BACKENDS, open_url, register


def open_transport(
    url: str | None = None,
    *,
    can_interface: str | None = None,
    can_channel: str | None = None,
    can_bitrate: int = 500000,
    can_tx_id: int | None = None,
    can_rx_id: int | None = None,
    baudrate: int = 115200,
    open_timeout: float = 5.0,
) -> Transport:
    """Open the transport a URL (or the CAN flags, as ``can://INTERFACE/CHANNEL``) names."""
    from sparsepose.core.errors import SparseposeError

    if can_interface or can_channel:
        if not can_interface or not can_channel:
            raise SparseposeError("CAN needs both --can-interface and --can-channel (or a can://IFACE/CHANNEL URL)")
        if url:
            raise SparseposeError(f"give either a device URL ({url}) or --can-interface/--can-channel, not both")
        url = f"can://{can_interface}/{can_channel}"
    options = LinkOptions(
        baudrate=baudrate, open_timeout=open_timeout, can_bitrate=can_bitrate, can_tx_id=can_tx_id, can_rx_id=can_rx_id
    )
    return open_url(url or "", options)


__all__ = ["BACKENDS", "LinkClosed", "LinkOptions", "Transport", "open_transport", "open_url", "register"]
