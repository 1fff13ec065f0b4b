"""``python3 -m sparsepose.codegen.pubkey``: the firmware's ``sp_pubkey.h`` (firmware/update.mk, PUBKEY=)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sparsepose.codegen import pubkey
from sparsepose.core.keys import generate, public_key_c_header, public_raw


def test_the_header_holds_the_key_and_is_rewritten_only_when_it_changes(tmp_path: Path) -> None:
    key, pub = generate(tmp_path / "k")
    out = tmp_path / "sp_pubkey.h"
    assert pubkey.main(["--key", str(pub), "--out", str(out)]) == 0
    text = out.read_text()
    assert text == public_key_c_header(pub) and "SP_PUBKEY_NONE" not in text
    assert ", ".join(f"0x{b:02x}" for b in public_raw(pub)) in text
    os.utime(out, (1, 1))
    assert pubkey.main(["--key", str(key), "--out", str(out)]) == 0  # the private file: its public half
    assert out.stat().st_mtime == 1  # same text: not rewritten, so make rebuilds nothing
    assert pubkey.main(["--none", "--out", str(out)]) == 0
    assert "#define SP_PUBKEY_NONE 1" in out.read_text() and "sp_pubkey[32]" not in out.read_text()
    _, other = generate(tmp_path / "other")
    assert not pubkey.write_if_changed(out, pubkey.header_text(None))
    assert pubkey.write_if_changed(out, pubkey.header_text(other))
    assert out.read_text() == public_key_c_header(other)


@pytest.mark.parametrize("content", [None, b"not a key\n"])
def test_a_bad_key_file_is_an_error_naming_it(tmp_path: Path, content: bytes | None) -> None:
    path = tmp_path / "missing.pub"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "sp_pubkey.h"
    res = subprocess.run(
        [sys.executable, "-m", "sparsepose.codegen.pubkey", "--key", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and res.stderr.startswith("error: ") and "Traceback" not in res.stderr
    assert str(path) in res.stderr and not out.exists()


def test_key_and_none_are_exclusive(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as exc:
        pubkey.main(["--none", "--key", "k.pub", "--out", str(tmp_path / "h")])
    assert exc.value.code == 2
