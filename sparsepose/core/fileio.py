"""Safe output files: write to a temporary name beside the target, then rename atomically.

Every output of every command goes through :func:`atomic_path` (files) or :func:`output_folder`
(folders), so that

* an OS error — a folder given as ``--out``, a path through a file, a read-only folder, a full
  disk — is one :class:`SparseposeError` naming the path and the reason, never a traceback;
* an existing file is replaced only when asked (``--force``);
* a failure, Ctrl-C (SIGINT) or SIGTERM leaves no half-written output and no hidden temporary
  file behind: temporary files are registered while they exist, and a signal handler (installed
  only while there are any) unlinks them and then does what the signal would have done without
  it (the previous handler, or the default action: the process ends *by that signal*).
"""

from __future__ import annotations

import contextlib
import errno
import os
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from sparsepose.core.errors import SparseposeError

_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_temps: set[Path] = set()
_previous: dict[int, Any] = {}
_lock = threading.Lock()


def describe_os_error(exc: OSError) -> str:
    """The reason in words (``permission denied``), not ``[Errno 13] Permission denied: '...'``."""
    reasons = {
        errno.EACCES: "permission denied",
        errno.EPERM: "permission denied",
        errno.EROFS: "the file system is read-only",
        errno.ENOTDIR: "a part of the path is a file, not a folder",
        errno.EISDIR: "it is a folder",
        errno.ENOSPC: "no space left on the device",
        errno.EDQUOT: "disk quota exceeded",
        errno.ENAMETOOLONG: "the name is too long",
        errno.EEXIST: "a file of that name is in the way",
        errno.ENOENT: "no such folder",
    }
    return reasons.get(exc.errno or 0, (exc.strerror or str(exc)).lower())


def check_writable(path: Path, overwrite: bool) -> None:
    """Refuse a folder or special file, and an existing file unless the user asked (``--force``)."""
    path = Path(path)
    try:
        if path.is_dir():
            raise SparseposeError(f"cannot write {path}: it is a folder; give a file name")
        if path.exists() and not path.is_file():
            # a device, FIFO or socket: renaming a file onto /dev/null (as root) would replace it
            raise SparseposeError(f"cannot write {path}: it is not a regular file")
        if path.exists() and not overwrite:
            raise SparseposeError(f"{path} already exists; pass --force to overwrite it")
    except OSError as exc:
        raise SparseposeError(f"cannot write {path}: {describe_os_error(exc)}") from None


def check_output(path: str | os.PathLike, overwrite: bool) -> Path:
    """Everything about an output file that can be known before the work: call it first.

    The path is not a folder, does not exist (or ``overwrite``), no part of it is a file, and the
    nearest existing folder on it is writable. :func:`atomic_path` checks again when it writes.
    """
    target = Path(path)
    check_writable(target, overwrite)
    try:
        folder = target.parent
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir():
            raise SparseposeError(f"cannot write {target}: {folder} is a file, not a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise SparseposeError(f"cannot write {target}: permission denied in {folder}")
    except OSError as exc:
        raise SparseposeError(f"cannot write {target}: {describe_os_error(exc)}") from None
    return target


def output_folder(path: str | os.PathLike) -> Path:
    """Create the folder ``path`` (and its parents) for output, or say why it cannot be."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise SparseposeError(f"cannot write into {folder}: it exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SparseposeError(f"cannot create the folder {folder}: {describe_os_error(exc)}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise SparseposeError(f"cannot write into {folder}: permission denied")
    return folder


def _on_signal(signum: int, frame: FrameType | None) -> None:
    """Unlink the registered temporary files, then let the signal do what it would have done."""
    with _lock:
        temps = list(_temps)
        _temps.clear()
    for tmp in temps:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
    previous = _previous.get(signum, signal.SIG_DFL)
    if callable(previous):
        previous(signum, frame)  # e.g. Python's default SIGINT handler: KeyboardInterrupt
        return
    if previous == signal.SIG_IGN:
        return
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)  # the default action: end by this signal (exit status 128 + n)


def _register(tmp: Path) -> None:
    with _lock:
        first = not _temps
        _temps.add(tmp)
    if first and threading.current_thread() is threading.main_thread():
        for sig in _SIGNALS:
            current = signal.getsignal(sig)
            if current is not _on_signal:
                _previous[sig] = current
                signal.signal(sig, _on_signal)


def _unregister(tmp: Path) -> None:
    with _lock:
        _temps.discard(tmp)
        last = not _temps
    if last and threading.current_thread() is threading.main_thread():
        for sig, previous in list(_previous.items()):
            if signal.getsignal(sig) is _on_signal:
                signal.signal(sig, previous if previous is not None else signal.SIG_DFL)
            del _previous[sig]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``path`` only on success.

    A failure, Ctrl-C or SIGTERM leaves no half-written output behind; OS errors while creating,
    writing or renaming become a :class:`SparseposeError` naming ``path``.
    """
    target = check_output(path, overwrite)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=target.parent)
    except OSError as exc:
        raise SparseposeError(f"cannot write {target}: {describe_os_error(exc)}") from None
    tmp_path = Path(tmp)
    _register(tmp_path)
    try:
        os.close(fd)
        try:
            yield tmp_path
        except OSError as exc:
            raise SparseposeError(f"cannot write {target}: {describe_os_error(exc)}") from None
        try:
            # mkstemp creates 0600; give the file the mode a plain open() would (0666 less the umask).
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp_path, 0o666 & ~umask)
            os.replace(tmp_path, target)
        except OSError as exc:
            raise SparseposeError(f"cannot write {target}: {describe_os_error(exc)}") from None
    finally:
        with contextlib.suppress(OSError):
            if tmp_path.exists():
                tmp_path.unlink()
        _unregister(tmp_path)
