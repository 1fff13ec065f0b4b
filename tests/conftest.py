"""Shared fixtures: the location of the third-party recordings in ``../shared/data``; SIGINT delivered."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

# A launcher without job control (`pytest ... &` in a script, nohup) starts the run with SIGINT
# ignored, and an ignored signal stays ignored across exec: the Ctrl-C tests (the CLI's, the
# executor's, the stream's) would see neither KeyboardInterrupt nor a child that stops. A handler,
# unlike SIG_IGN, is reset to the default in every child.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def shared_data_dir() -> Path | None:
    """``$SPARSEPOSE_SHARED_DATA`` when set (and then only it, so a run can prove the skips), else
    ``shared/data`` beside the repository."""
    env = os.environ.get("SPARSEPOSE_SHARED_DATA")
    path = Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"
    return path if path.is_dir() else None


@pytest.fixture
def shared_data() -> Path:
    """``../shared/data`` (or ``$SPARSEPOSE_SHARED_DATA``); skips the test when it is absent."""
    d = shared_data_dir()
    if d is None:
        pytest.skip("shared data folder not present (set SPARSEPOSE_SHARED_DATA)")
    return d
