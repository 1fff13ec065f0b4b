"""``--executor SPEC`` -> an executor, chosen by the URL scheme of SPEC.

``local`` (this process), ``local:N`` (N spawned worker processes), ``dask://HOST:PORT`` (a Dask
scheduler). A backend is one entry of :data:`SCHEMES`: ``ray://HOST:PORT`` would be a module with
the three methods of :class:`base.Executor` and the line ``"ray": _ray``.
"""

from __future__ import annotations

from collections.abc import Callable

from sparsepose.core.errors import SparseposeError

from .base import Executor

USAGE = "local, local:N (N worker processes) or dask://HOST:PORT"


def _local(rest: str) -> Executor:
    if not rest:
        from .serial import SerialExecutor

        return SerialExecutor()
    try:
        n = int(rest)
    except ValueError:
        n = 0
    if n < 1:
        raise SparseposeError(f"--executor local:{rest}: the number of worker processes must be a positive "
                              f"integer, as in local:2")  # fmt: skip
    from .processes import ProcessExecutor

    return ProcessExecutor(n)


def _dask(rest: str) -> Executor:
    address = rest[2:] if rest.startswith("//") else ""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or "/" in address:
        raise SparseposeError(f"--executor dask:{rest}: expected dask://HOST:PORT, e.g. dask://127.0.0.1:8786")
    from .daskexec import DaskExecutor

    return DaskExecutor(address)


#: URL scheme -> factory of the part after ``scheme:``.
SCHEMES: dict[str, Callable[[str], Executor]] = {"local": _local, "dask": _dask}


def make(spec: str) -> Executor:
    """The executor of ``spec``; an unknown scheme or a malformed spec is an error naming the choices."""
    scheme, sep, rest = spec.partition(":")
    if scheme not in SCHEMES or (scheme == "local" and sep and not rest):
        raise SparseposeError(f"--executor {spec!r}: unknown executor; use {USAGE}")
    return SCHEMES[scheme](rest)
