"""Firmware images for ``sparsepose flash``: read an ELF, Intel HEX or raw binary and check it against a
board's description before anything is written.

Checks, each refused with an error naming the file and the reason:

* the format parses completely (pyelftools, intelhex; a truncated file fails here);
* ELF: 32-bit ARM (a host build is x86-64), the soft-float ABI when the board's is soft (the
  firmware never uses the FPU: a hard-float image would not run the same code), an architecture
  the board's core executes (``.ARM.attributes`` Tag_CPU_arch: ARMv7E-M code is refused on an
  ARMv6-M core);
* every byte it loads lies in the board's flash (``BOARD_FLASH_ORIGIN``/``SIZE``), so another
  board's build (mps2 images load at 0x0, STM32 flash is at 0x08000000) is refused, and the total
  fits the flash;
* the vector table at the start of flash: an initial stack pointer inside the board's RAM and a
  Thumb reset handler inside the image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sparsepose.codegen.build import Board
from sparsepose.core.errors import SparseposeError

FORMATS = ("elf", "hex", "bin")

# Tag_CPU_arch (ARM ELF attributes) -> rank of the M-profile architecture it needs
_ARCH_RANK = {11: 0, 12: 0, 10: 1, 13: 2, 16: 1, 17: 3}  # v6-M, v6S-M, v7 (-M), v7E-M, v8-M.base, v8-M.main
_ARCH_NAME = {
    11: "ARMv6-M",
    12: "ARMv6S-M",
    10: "ARMv7-M",
    13: "ARMv7E-M",
    16: "ARMv8-M baseline",
    17: "ARMv8-M mainline",
}
_BOARD_RANK = {"armv6m": 0, "armv7m": 1, "armv7em": 2, "armv8m.main": 3}
EF_ARM_ABI_FLOAT_HARD = 0x400


@dataclass
class Image:
    """A firmware image: where its bytes go (load addresses, contiguous segments) and what it is."""

    path: Path
    format: str
    segments: list[tuple[int, bytes]]
    entry: int | None = None
    arch: str = ""

    @property
    def size(self) -> int:
        return sum(len(data) for _, data in self.segments)

    @property
    def start(self) -> int:
        return min(addr for addr, _ in self.segments)

    @property
    def end(self) -> int:
        return max(addr + len(data) for addr, data in self.segments)

    def read(self, addr: int, n: int) -> bytes | None:
        """``n`` bytes at ``addr`` when one segment holds them all, else None."""
        for start, data in self.segments:
            if start <= addr and addr + n <= start + len(data):
                return data[addr - start : addr - start + n]
        return None


def guess_format(path: Path) -> str:
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head == b"\x7fELF":
        return "elf"
    if head[:1] == b":":
        return "hex"
    return "bin"


def load_image(path: str | Path, board: Board, fmt: str | None = None, address: int | None = None) -> Image:
    """Read ``path`` (format from its content unless ``fmt``) and check it against ``board``."""
    p = Path(path)
    if not p.is_file():
        raise SparseposeError(f"image {p} does not exist")
    if p.stat().st_size == 0:
        raise SparseposeError(f"image {p} is empty")
    fmt = fmt or guess_format(p)
    if fmt not in FORMATS:
        raise SparseposeError(f"image {p}: unknown format {fmt!r} (use {', '.join(FORMATS)})")
    if address is not None and fmt != "bin":
        raise SparseposeError(f"image {p}: --address is for raw .bin images (an {fmt} file has its own addresses)")
    if board.kind != "cross":
        raise SparseposeError(f"board {board.name} is not flashed (it runs natively); pick a microcontroller board")
    if fmt == "elf":
        image = _load_elf(p, board)
    elif fmt == "hex":
        image = _load_hex(p)
    else:
        image = Image(p, "bin", [(board.flash_origin if address is None else address, p.read_bytes())])
    check_image(image, board)
    return image


def _load_elf(p: Path, board: Board) -> Image:
    from elftools.common.exceptions import ELFError
    from elftools.elf.elffile import ELFFile

    try:
        with open(p, "rb") as fh:
            elf = ELFFile(fh)
            machine, eclass, flags, entry = elf["e_machine"], elf.elfclass, elf["e_flags"], elf["e_entry"]
            if machine != "EM_ARM" or eclass != 32:
                what = "a host build?" if machine in ("EM_X86_64", "EM_386", "EM_AARCH64") else "not for a Cortex-M"
                raise SparseposeError(
                    f"image {p} is a {eclass}-bit {machine} ELF ({what}), not a 32-bit ARM one for board {board.name}"
                )
            segments = []
            for seg in elf.iter_segments():
                if seg["p_type"] != "PT_LOAD" or seg["p_filesz"] == 0:
                    continue
                data = seg.data()
                if len(data) != seg["p_filesz"]:
                    raise SparseposeError(
                        f"image {p} is truncated (a segment has {len(data)} of {seg['p_filesz']} bytes)"
                    )
                segments.append((int(seg["p_paddr"]), data))
            arch = _elf_arch(elf)
    except (ELFError, OSError, ValueError, KeyError, AssertionError) as exc:
        raise SparseposeError(f"image {p} is not a readable ELF file (truncated or damaged: {exc})") from None
    if not segments:
        raise SparseposeError(f"image {p} has nothing to load (no PT_LOAD segment with data)")
    if flags & EF_ARM_ABI_FLOAT_HARD and board.float_abi == "soft":
        raise SparseposeError(f"image {p} uses the hard-float ABI; board {board.name} builds are soft-float")
    if arch is not None:
        need, have = _ARCH_RANK.get(arch), _BOARD_RANK.get(board.isa)
        if need is not None and have is not None and need > have:
            raise SparseposeError(
                f"image {p} is {_ARCH_NAME[arch]} code; board {board.name}'s {board.core} ({board.isa}) cannot run it"
            )
    return Image(p, "elf", segments, entry=int(entry), arch=_ARCH_NAME.get(arch, "") if arch is not None else "")


def _elf_arch(elf) -> int | None:
    sec = elf.get_section_by_name(".ARM.attributes")
    if sec is None or not hasattr(sec, "iter_subsections"):
        return None
    for sub in sec.iter_subsections():
        for subsub in sub.iter_subsubsections():
            for attr in subsub.iter_attributes():
                if attr.tag == "TAG_CPU_ARCH":
                    return int(attr.value)
    return None


def _load_hex(p: Path) -> Image:
    from intelhex import IntelHex, IntelHexError

    text = p.read_bytes().rstrip()
    if not text.endswith(b":00000001FF"):
        raise SparseposeError(f"image {p} is truncated (an Intel HEX file ends with the :00000001FF record)")
    ih = IntelHex()
    try:
        ih.loadhex(str(p))
    except (IntelHexError, ValueError, UnicodeDecodeError) as exc:
        raise SparseposeError(f"image {p} is not a valid Intel HEX file: {exc}") from None
    segments = [(start, ih.tobinstr(start=start, end=end - 1)) for start, end in ih.segments()]
    if not segments:
        raise SparseposeError(f"image {p} holds no data records")
    start_addr = ih.start_addr or {}
    entry = start_addr.get("EIP")
    return Image(p, "hex", segments, entry=entry)


def check_image(image: Image, board: Board) -> None:
    """Addresses inside the board's flash, the size within it, a plausible vector table."""
    lo, hi = board.flash_origin, board.flash_origin + board.flash_size
    for addr, data in image.segments:
        if addr < lo or addr + len(data) > hi:
            raise SparseposeError(
                f"image {image.path} loads 0x{addr:08x}..0x{addr + len(data):08x}, outside board {board.name}'s "
                f"flash 0x{lo:08x}..0x{hi:08x} (a build for another board?)"
            )
    if image.size > board.flash_size:
        raise SparseposeError(
            f"image {image.path} is {image.size} bytes, more than board {board.name}'s "
            f"{board.flash_size} bytes of flash"
        )
    vec = image.read(lo, 8)
    if vec is None:
        raise SparseposeError(f"image {image.path} has no vector table at the start of flash (0x{lo:08x})")
    sp, reset = int.from_bytes(vec[:4], "little"), int.from_bytes(vec[4:], "little")
    if not board.ram_origin < sp <= board.ram_origin + board.ram_size:
        raise SparseposeError(
            f"image {image.path}: initial stack pointer 0x{sp:08x} is outside board "
            f"{board.name}'s RAM 0x{board.ram_origin:08x}..0x{board.ram_origin + board.ram_size:08x}"
        )
    if not reset & 1 or not image.start <= (reset & ~1) < image.end:
        raise SparseposeError(f"image {image.path}: reset vector 0x{reset:08x} is not Thumb code inside the image")
