"""Transports by URL scheme, like python-can's ``BACKENDS``: one backend class per scheme.

``open_url(url)`` takes the scheme before ``://`` (a URL without one, such as ``/dev/ttyUSB0`` or
``COM3``, is a serial port), imports the module that backend lives in on first use (so opening a
serial port never imports python-can, and a missing optional package only matters to its own
scheme) and calls the class's ``from_url``. An unknown scheme is an error that lists the known ones.
Another backend registers itself with :func:`register`.
"""

from __future__ import annotations

import importlib
import re

from sparsepose.core.errors import SparseposeError

from .base import LinkOptions, Transport

_SERIAL = ("sparsepose.host.transports.serial", "SerialTransport")

#: URL scheme -> (module, class); the class is a :class:`Transport` with ``from_url``
BACKENDS: dict[str, tuple[str, str]] = {
    "serial": _SERIAL,  # serial:///dev/ttyUSB0, or a bare path / COM port
    "socket": _SERIAL,  # socket://HOST:PORT (pyserial): TCP, e.g. an emulated device's UART
    "rfc2217": _SERIAL,  # rfc2217://HOST:PORT (pyserial): a remote serial port
    "loop": _SERIAL,  # loop:// (pyserial): every byte comes back (tests of a wrong device)
    "can": ("sparsepose.host.transports.can", "CanTransport"),  # can://INTERFACE/CHANNEL, ISO-TP
    "inproc": ("sparsepose.host.transports.inproc", "InprocTransport"),  # the C device in this process
}

_SCHEME = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*)://")


def register(scheme: str, module: str, cls: str) -> None:
    """Make ``scheme://...`` URLs open with ``module.cls`` (a :class:`Transport` subclass)."""
    if not _SCHEME.match(f"{scheme}://"):
        raise ValueError(f"{scheme!r} is not a URL scheme")
    BACKENDS[scheme.lower()] = (module, cls)


def scheme_of(url: str) -> str:
    """The URL's scheme in lower case; ``serial`` for a bare device path or port name."""
    m = _SCHEME.match(url)
    return m.group(1).lower() if m else "serial"


def backend(scheme: str) -> type[Transport]:
    """The transport class registered for ``scheme`` (imported now)."""
    if scheme not in BACKENDS:
        known = ", ".join(f"{s}://" for s in sorted(BACKENDS))
        raise SparseposeError(
            f"unknown link scheme {scheme}:// (known: {known}, or a serial port path such as /dev/ttyUSB0)"
        )
    module, name = BACKENDS[scheme]
    try:
        cls = getattr(importlib.import_module(module), name)
    except ImportError as exc:
        raise SparseposeError(f"the {scheme}:// transport needs {exc.name or 'a missing package'}: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, Transport)):
        raise SparseposeError(f"{module}.{name} registered for {scheme}:// is not a Transport")
    return cls


def open_url(url: str, options: LinkOptions | None = None) -> Transport:
    """Open the transport ``url`` names, by its scheme."""
    if not url:
        raise SparseposeError(
            "no device URL given (e.g. socket://127.0.0.1:5000, /dev/pts/3, can://slcan/..., inproc:///path/model.spz)"
        )
    return backend(scheme_of(url)).from_url(url, options or LinkOptions())
