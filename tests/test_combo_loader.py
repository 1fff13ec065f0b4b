"""The loader (firmware/src/sp_image.c) over ``mlp+nns`` images: every check of
tests/test_update_loader.py (bit-exact run and switch on host, ASan/UBSan and mps2-an386, the INFO
signature, self-test failures, malformed sections, lying counts, header order, byte flips, the
libFuzzer harness) on the combination's images, and the refusals of the combination's own section
(T_COMBINE: missing, in another kind, α out of range, reserved bytes, duplicated) and of a half
without one of its members.
"""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from test_update_loader import SECTIONS, SELFTEST, Case, check_files, sections_at, with_payload_len
from test_update_loader import test_fuzz_image_load_short_run as test_fuzz_image_load_short_run  # noqa: F401
from test_update_loader import test_header_checks_in_spec_order as test_header_checks_in_spec_order  # noqa: F401
from test_update_loader import test_images_run_bit_exact_and_switch as test_images_run_bit_exact_and_switch  # noqa: F401
from test_update_loader import (  # noqa: F401
    test_loaded_signature_equals_the_compiled_one as test_loaded_signature_equals_the_compiled_one,
)
from test_update_loader import test_lying_counts_are_refused as test_lying_counts_are_refused  # noqa: F401
from test_update_loader import (  # noqa: F401
    test_malformed_sections_are_refused_with_their_index as test_malformed_sections_are_refused_with_their_index,
)
from test_update_loader import (  # noqa: F401
    test_random_byte_flips_are_refused_or_caught as test_random_byte_flips_are_refused_or_caught,
)
from test_update_loader import test_selftest_failure_names_the_vector as test_selftest_failure_names_the_vector  # noqa: F401

from sparsepose.codegen import image
from sparsepose.core.quantisation import Q_ONE

pytestmark = pytest.mark.slow  # trains models and builds firmware


@pytest.fixture(scope="module")
def case(folder: Path) -> Case:
    return Case(folder, "mlp+nns")


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from link_fixtures import shared_folder

    return shared_folder(tmp_path_factory)


def _section(img: bytes, tag: int) -> tuple[int, int, int]:
    """(index, position, length) of the first section with ``tag``."""
    return next((i, pos, n) for i, (pos, t, n) in enumerate(sections_at(img)) if t == tag)


def _without(img: bytes, tag: int) -> bytes:
    """The image with its (first) ``tag`` section cut out (payload length and section count fixed)."""
    _, pos, n = _section(img, tag)
    size = 8 + n + (-n) % 8
    b = with_payload_len(bytearray(img[:pos] + img[pos + size :]), -size)
    struct.pack_into("<H", b, 48, struct.unpack_from("<H", b, 48)[0] - 1)
    return bytes(b)


def _with_section(img: bytes, after_tag: int, tag: int, data: bytes) -> bytes:
    """The image with a ``tag`` section inserted after its ``after_tag`` section."""
    _, pos, n = _section(img, after_tag)
    at = pos + 8 + n + (-n) % 8
    sec = struct.pack("<HHI", tag, image.ANY_HALF, len(data)) + data + b"\0" * ((-len(data)) % 8)
    b = with_payload_len(bytearray(img[:at] + sec + img[at:]), len(sec))
    struct.pack_into("<H", b, 48, struct.unpack_from("<H", b, 48)[0] + 1)
    return bytes(b)


def test_combination_section_refusals(case: Case, folder: Path, tmp_path: Path) -> None:
    img = case.images[0]
    n_sec = len(sections_at(img))
    idx, pos, _ = _section(img, image.T_COMBINE)
    ws_idx = _section(img, image.T_WORKSPACE)[0]
    assert idx == ws_idx + 1  # right after the workspace (codegen/image.py)

    def alpha(value: int, reserved: bytes = bytes(6)) -> bytes:
        b = bytearray(img)
        b[pos + 8 : pos + 16] = struct.pack("<H", value) + reserved
        return bytes(b)

    def patched_half(off: int, value: int) -> bytes:
        _, hpos, _ = _section(img, image.T_HALF)
        b = bytearray(img)
        b[hpos + 8 + off] = value
        return bytes(b)

    mlp_img = image.build_image(Case(folder, "mlp").ims[0])
    cases = [
        ("no T_COMBINE", _without(img, image.T_COMBINE), ("load", SECTIONS, n_sec - 1)),
        ("alpha 2^14 + 1", alpha(Q_ONE + 1), ("load", SECTIONS, idx)),
        ("alpha 0xFFFF", alpha(0xFFFF), ("load", SECTIONS, idx)),
        ("reserved byte", alpha(case.ims[0].alpha_q14, b"\0\0\0\1\0\0"), ("load", SECTIONS, idx)),
        (
            "two T_COMBINE",
            _with_section(img, image.T_COMBINE, image.T_COMBINE, struct.pack("<H6x", 100)),
            ("load", SECTIONS, idx + 1),
        ),
        (
            "T_COMBINE in an MLP image",
            _with_section(mlp_img, image.T_WORKSPACE, image.T_COMBINE, struct.pack("<H6x", 100)),
            ("load", SECTIONS, ws_idx + 1),
        ),
        ("no angle table", _without(img, image.T_ANGLE_TABLE), ("load", SECTIONS, n_sec - 1)),
        ("a half without layers", patched_half(4, 0), ("load", SECTIONS, _section(img, image.T_HALF)[0])),
        (
            "kind 1: T_COMBINE in an NNS image",
            img[:8] + b"\1" + img[9:],
            ("load", SECTIONS, idx),
        ),
        ("alpha 1 (the MLP alone)", alpha(Q_ONE), ("selftest", SELFTEST, 0)),
        ("alpha 0 (the NNS alone)", alpha(0), ("selftest", SELFTEST, 0)),
    ]
    got = check_files(case, [c[1] for c in cases], tmp_path)
    for (what, _, want), result in zip(cases, got, strict=True):
        assert result == want, what
    assert check_files(case, [img], tmp_path / "ok") == [("ok", 0, 0)]
