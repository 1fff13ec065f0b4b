"""Memory bounds: estimate what a piece of work will allocate and refuse it *before* it starts.

A command that would need more memory than the machine has ends, without this check, in a
``MemoryError`` traceback or in the kernel's OOM killer (``data import F.bvh --rate 1e7`` grows until
it is killed). Every estimate here is the number of bytes of the large arrays the work allocates,
``bytes = elements × itemsize × copies``, computed in Python integers (no overflow), and compared with

    limit = SPARSEPOSE_MEMORY_LIMIT  (bytes, or with a K/M/G/T suffix, powers of 1024)
          | MEMORY_FRACTION × available RAM (MemAvailable in /proc/meminfo; total RAM as fallback)

so that the user sees ``error: ... needs about 75.3 GiB, more than the memory limit of 12.0 GiB ...``
and can raise the limit deliberately (``SPARSEPOSE_MEMORY_LIMIT=64G``) when they know better.
"""

from __future__ import annotations

import math
import os
import re

from sparsepose.core.errors import SparseposeError

ENV_VAR = "SPARSEPOSE_MEMORY_LIMIT"
#: Share of the available RAM one command may plan to use (the rest: Python, numpy temporaries).
MEMORY_FRACTION = 0.75
_FALLBACK_BYTES = 4 << 30
_SUFFIX = {"": 1, "B": 1, "K": 1 << 10, "M": 1 << 20, "G": 1 << 30, "T": 1 << 40}


def parse_size(text: str) -> int:
    """Bytes of a size like ``512M``, ``12G``, ``1.5G`` or ``1000000`` (powers of 1024)."""
    m = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([KMGT]?)(?:I?B)?\s*", text.upper())
    if not m:
        raise SparseposeError(f"{ENV_VAR}={text!r}: give a size in bytes, e.g. 8G, 512M or 1000000")
    value = float(m.group(1)) * _SUFFIX[m.group(2)]
    if not math.isfinite(value) or value < 1:
        raise SparseposeError(f"{ENV_VAR}={text!r}: the limit must be at least 1 byte")
    return int(value)


def available_memory() -> int:
    """Bytes of RAM available now (MemAvailable), or total RAM where /proc/meminfo is missing."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return _FALLBACK_BYTES


def memory_limit() -> int:
    """The limit in bytes: ``SPARSEPOSE_MEMORY_LIMIT`` when set, else a fraction of the free RAM."""
    text = os.environ.get(ENV_VAR, "").strip()
    if text:
        return parse_size(text)
    return int(available_memory() * MEMORY_FRACTION)


def format_bytes(n: float) -> str:
    for unit, size in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} bytes"


def array_bytes(shape: tuple[int, ...] | list[int], itemsize: int, copies: int = 1) -> int:
    """``prod(shape) × itemsize × copies`` in exact integers (a huge declared shape cannot overflow)."""
    n = 1
    for d in shape:
        n *= int(d)
    return n * int(itemsize) * int(copies)


def check_memory(need: int, what: str, limit: int | None = None) -> None:
    """Refuse work that would need more than the memory limit; ``what`` names the work."""
    lim = memory_limit() if limit is None else limit
    if need > lim:
        raise SparseposeError(
            f"{what} needs about {format_bytes(need)}, more than the memory limit of {format_bytes(lim)}; "
            f"use smaller inputs or set {ENV_VAR} (e.g. {ENV_VAR}=64G) if the machine really has that much"
        )


#: Bytes one frame of a dataset occupies: quat (23×4) + position (3) float32, plus float64
#: working copies while resampling or synthesising (the factor the estimates below use).
FRAME_BYTES = (23 * 4 + 3) * 4
WORKING_COPIES = 4


def check_frames(frames: float, what: str, limit: int | None = None) -> None:
    """Refuse making a dataset of ``frames`` frames when its arrays and working copies would not fit."""
    if not math.isfinite(frames):
        raise SparseposeError(f"{what}: the number of frames is not finite")
    check_memory(int(max(frames, 0)) * FRAME_BYTES * WORKING_COPIES, what, limit)
