"""Output paths and signals (issue 16): every OS error is one ``error:`` naming the path, and no
temporary file survives SIGINT or SIGTERM during a save."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest
from test_core_dataset import make_dataset

from sparsepose.cli import main
from sparsepose.core import dataset, fileio
from sparsepose.core.errors import SparseposeError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def spd(tmp_path: Path) -> Path:
    return dataset.save(make_dataset(), tmp_path / "in.spd")


def _synth(out: Path, *extra: str) -> list[str]:
    return ["data", "synth", "--out", str(out), "--subjects", "1", "--minutes", "0.1", "--rate", "60", *extra]


def test_a_folder_as_out_is_refused_with_and_without_force(tmp_path, capsys):
    folder = tmp_path / "somewhere"
    folder.mkdir()
    for extra in ((), ("--force",)):
        assert main(_synth(folder, *extra)) == 2
        err = capsys.readouterr().err
        assert err == f"error: cannot write {folder}: it is a folder; give a file name\n"  # before any work
    assert list(folder.iterdir()) == []


def test_a_path_through_a_file(tmp_path, capsys, spd):
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    out = blocker / "x.spd"
    assert main(_synth(out)) == 2
    assert capsys.readouterr().err == f"error: cannot write {out}: {blocker} is a file, not a folder\n"
    deeper = blocker / "a" / "b.png"
    assert main(["data", "view", str(spd), "--out", str(deeper)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(["codegen", "none.spz", "--out", str(blocker)]) == 2  # a missing model comes first
    assert capsys.readouterr().err.startswith("error: ")


def test_a_device_or_fifo_is_never_replaced(tmp_path, capsys):
    fifo = tmp_path / "pipe.spd"
    os.mkfifo(fifo)
    for target in (Path("/dev/null"), fifo):
        assert main(_synth(target, "--force")) == 2
        assert capsys.readouterr().err == f"error: cannot write {target}: it is not a regular file\n"
    assert Path("/dev/null").is_char_device() and fifo.is_fifo()


def test_a_missing_parent_folder_is_created(tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "s.spd"
    assert main(_synth(out)) == 0
    assert out.is_file()


def test_output_folder_helper(tmp_path):
    assert fileio.output_folder(tmp_path / "a" / "b").is_dir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(SparseposeError, match="exists and is not a folder"):
        fileio.output_folder(tmp_path / "f")
    with pytest.raises(SparseposeError, match="a part of the path is a file"):
        fileio.output_folder(tmp_path / "f" / "g")


_AS_NOBODY = shutil.which("setpriv") is not None and os.geteuid() == 0


@pytest.mark.skipif(not (_AS_NOBODY or os.geteuid() != 0), reason="needs a non-root user (setpriv as root)")
def test_a_read_only_folder_for_a_non_root_user(tmp_path):
    # pytest's own temporary folders are private to root: use one the other user can reach
    base = Path(tempfile.mkdtemp(prefix="sp-ro-"))
    try:
        _read_only_case(base)
    finally:
        (base / "ro").chmod(0o755)
        shutil.rmtree(base)


def _read_only_case(base: Path) -> None:
    base.chmod(0o755)
    ro = base / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    script = textwrap.dedent(f"""
        from sparsepose.core.fileio import atomic_path
        from sparsepose.core.errors import SparseposeError
        try:
            with atomic_path({str(ro / "x.spd")!r}) as tmp:
                tmp.write_text("never")
        except SparseposeError as exc:
            print(exc)
    """)
    cmd = [sys.executable, "-c", script]
    if os.geteuid() == 0:
        cmd = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *cmd]
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=60)
    assert proc.stdout.strip() == f"cannot write {ro / 'x.spd'}: permission denied in {ro}", proc.stderr
    assert list(ro.iterdir()) == []


_SAVER = """
import sys, time
from pathlib import Path
from sparsepose.core.fileio import atomic_path
out = Path(sys.argv[1])
try:
    with atomic_path(out) as tmp:
        tmp.write_bytes(b"half-written")
        print(tmp, flush=True)
        time.sleep(60)
except KeyboardInterrupt:
    sys.exit(130)
"""


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, -signal.SIGTERM), (signal.SIGINT, 130)])
def test_no_temporary_file_survives_a_signal_during_a_save(tmp_path, sig, status):
    out = tmp_path / "out.spd"
    proc = subprocess.Popen(
        [sys.executable, "-c", _SAVER, str(out)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    try:
        tmp = Path(proc.stdout.readline().strip())  # type: ignore[union-attr]
        assert tmp.exists() and tmp.parent == tmp_path
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == status  # SIGTERM still ends the process by SIGTERM
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert list(tmp_path.iterdir()) == []


def test_signal_handlers_are_restored_after_the_save(tmp_path):
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with fileio.atomic_path(tmp_path / "x.txt") as tmp:
        tmp.write_text("x")
        assert signal.getsignal(signal.SIGTERM) is fileio._on_signal
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_sigterm_during_a_real_save_leaves_nothing(tmp_path):
    # The CLI end to end: synthesise, then SIGTERM while the process is still running.
    out = tmp_path / "big.spd"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sparsepose.cli", *_synth(out)[:-6], "--subjects", "2", "--minutes", "2"],
        stderr=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None and not any(tmp_path.glob(".big.spd.*")):
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    assert not any(p.name.startswith(".big.spd.") for p in tmp_path.iterdir())
