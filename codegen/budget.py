"""Flash, RAM and time budgets of a model's firmware on a target (``sparsepose budget``).

Each target (``codegen/targets/*.json``, a real part or a core class) names the emulated board that
runs its core (``measure_board``: ``nrf51822`` for Cortex-M0/M0+ parts, ``mps2-an385`` M3,
``mps2-an386`` / ``stm32f405`` M4, ``mps2-an500`` M7, ``mps2-an505`` M33). The firmware
(``APP=cycles``) is built for that board and run under its qemu machine with ``-icount shift=0``.
qemu does not model a pipeline, wait states or multi-cycle instructions: it **counts instructions**,
and advances its virtual clock by a fixed time per instruction; the board's cycle counter (SysTick,
or TIMER0 on the nRF51) runs off that clock. The app first times a loop of known length
(``SUBS``/``BNE``, exactly 2 instructions per iteration) to get instructions per tick, then times
``sp_infer``. Latency at a target is ``instructions × cycles_per_instruction / clock``, where
``cycles_per_instruction`` is the target file's stated assumption for its core (not a measurement).

Flash comes from ``arm-none-eabi-size -A`` (sections) and ``arm-none-eabi-nm`` (model data are the
``spm_*`` symbols of the generated headers; the golden-vector inputs the app carries, ``sp_gv_*``,
are excluded), RAM from ``.data`` + ``.bss`` + the stack high-water mark measured by painting the
stack, and the per-function ``-fstack-usage`` numbers are reported beside it.
"""

from __future__ import annotations

import json
import math
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import build, codegen, golden, synthetic

TARGETS_DIR = Path(__file__).resolve().parent / "targets"
DEFAULT_BOARD = "mps2-an386"
NOTE = (
    "qemu counts instructions, not cycles: latency_ms = instructions x the target's assumed "
    "cycles_per_instruction / clock_hz"
)
FLASH_SECTIONS = (".text", ".rodata", ".ARM.exidx", ".data")


@dataclass(frozen=True)
class Target:
    name: str
    description: str
    core: str
    clock_hz: int
    flash_bytes: int
    ram_bytes: int
    simd: bool
    cycles_per_instruction: float = 1.0
    frame_hz: float = 60.0
    measure_board: str = DEFAULT_BOARD  # the emulated board whose core runs the measurement


#: the cores a target may name (the Cortex-M classes the emulated boards cover: ARMv6-M parts measure on
#: the Cortex-M0 board); a misspelt core would otherwise only label the report wrongly
KNOWN_CORES = ("cortex-m0", "cortex-m0plus", "cortex-m3", "cortex-m4", "cortex-m7", "cortex-m33")
#: field -> (type, lowest, highest, required). Numbers are finite and > 0; sizes up to 4 GiB (32-bit
#: addresses), clocks up to 10 GHz, frame rates up to 10 kHz, CPI up to 100.
TARGET_FIELDS: dict[str, tuple[type, float | None, float | None, bool]] = {
    "name": (str, None, None, True),
    "clock_hz": (int, 1, 10_000_000_000, True),
    "flash_bytes": (int, 1, 2**32, True),
    "ram_bytes": (int, 1, 2**32, True),
    "description": (str, None, None, False),
    "core": (str, None, None, False),
    "simd": (bool, None, None, False),
    "cycles_per_instruction": (float, 0.0, 100.0, False),
    "frame_hz": (float, 0.0, 10_000.0, False),
    "measure_board": (str, None, None, False),
    "cpi_note": (str, None, None, False),  # documentation only: where the CPI assumption comes from
}
#: bounds on a targets file: its size, the targets in it, and any text field
MAX_TARGETS_FILE_BYTES, MAX_TARGETS, MAX_TEXT = 1 << 20, 1000, 1000


def _field(data: dict, key: str, where: str) -> object:
    """One field of a target, checked against :data:`TARGET_FIELDS` (type first, then range)."""
    kind, lo, hi, _ = TARGET_FIELDS[key]
    value = data[key]
    # bool is an int to Python; an int is a fine float (JSON writes 60 for 60.0); nothing else converts
    ok = (isinstance(value, kind) and not (kind is int and isinstance(value, bool))) or (
        kind is float and isinstance(value, int) and not isinstance(value, bool)
    )
    if not ok:
        raise SparseposeError(f"{where}: field {key!r} must be {_KIND_WORDS[kind]}, not {json.dumps(value)[:60]}")
    if kind is str:
        if not value.strip() or len(value) > MAX_TEXT or not value.isprintable():
            raise SparseposeError(
                f"{where}: field {key!r} must be a non-empty printable text of at most {MAX_TEXT} characters"
            )
        return value
    if kind is float:
        value = float(value)
        if not math.isfinite(value):
            raise SparseposeError(f"{where}: field {key!r} must be a finite number, not {value}")
    if lo is not None and hi is not None:  # floats: lo < x <= hi (a CPI or rate of 0 is no rate); ints: lo <= n
        too_low = value <= lo if kind is float else value < lo
        if too_low or value > hi:
            low = f"> {lo:g}" if kind is float else f">= {lo}"
            raise SparseposeError(f"{where}: field {key!r} must be {low} and <= {hi:g}, not {value:g}")
    return value


_KIND_WORDS = {str: "a text", int: "an integer", float: "a number", bool: "true or false"}


def _target_from(data: object, where: str) -> Target:
    """The target schema, the one check of bundled and user target files alike.

    Required fields present, every field of its type (no ``"64000000"`` for a number, no ``true``
    for 1), numbers finite and positive within :data:`TARGET_FIELDS`' ranges, a known core and an
    emulated measuring board; an unknown field is refused, since it would be silently ignored (a
    ``clock_mhz`` that changes nothing).
    """
    if not isinstance(data, dict):
        raise SparseposeError(f"{where}: each target must be a JSON object, not {type(data).__name__}")
    unknown = sorted(set(data) - set(TARGET_FIELDS))
    if unknown:
        raise SparseposeError(
            f"{where}: unknown target field {unknown[0][:60]!r} (it would be ignored); the "
            f"fields are: {', '.join(TARGET_FIELDS)}"
        )
    missing = [k for k, (_, _, _, required) in TARGET_FIELDS.items() if required and k not in data]
    if missing:
        raise SparseposeError(
            f"{where}: a target needs name, clock_hz, flash_bytes, ram_bytes (missing {', '.join(missing)})"
        )
    where = f"{where}: target {data['name']!r}" if isinstance(data["name"], str) else where
    values = {k: _field(data, k, where) for k in TARGET_FIELDS if k in data}
    values.pop("cpi_note", None)
    values = {"description": "", "core": "cortex-m4", "simd": True, **values}  # the defaults of old files
    t = Target(**values)  # type: ignore[arg-type]
    if t.core not in KNOWN_CORES:
        raise SparseposeError(f"{where}: unknown core {t.core!r} (cores: {', '.join(KNOWN_CORES)})")
    if t.measure_board not in build.boards() or t.measure_board == "host":
        raise SparseposeError(
            f"{where} is measured on unknown board {t.measure_board!r} (boards: "
            f"{', '.join(b for b in build.boards() if b != 'host')})"
        )
    return t


def _no_constant(name: str) -> object:
    raise ValueError(f"{name} is not a number JSON allows")


def _no_duplicates(pairs: list[tuple[str, object]]) -> dict:
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"field {key[:60]!r} appears twice")
        out[key] = value
    return out


def read_targets_file(path: str | Path) -> list[Target]:
    """The targets of a JSON file (one object or a list of them), each through :func:`_target_from`.

    Bounded before parsing (size), and the parse refuses what ``json`` would otherwise accept or
    choke on: ``NaN``/``Infinity`` constants, a key given twice (the last would win silently),
    nesting too deep for the parser, numbers of more digits than Python converts.
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        if not path.is_file():
            raise SparseposeError(f"targets file {path} is not a file")
        if size > MAX_TARGETS_FILE_BYTES:
            raise SparseposeError(
                f"targets file {path} is {size} bytes; a targets file is at most {MAX_TARGETS_FILE_BYTES} bytes"
            )
        data = json.loads(
            path.read_bytes().decode("utf-8"), parse_constant=_no_constant, object_pairs_hook=_no_duplicates
        )
    except FileNotFoundError:
        raise SparseposeError(f"targets file {path} does not exist") from None
    except OSError as exc:
        raise SparseposeError(f"targets file {path} is not readable: {exc.strerror or exc}") from None
    except RecursionError:
        raise SparseposeError(f"targets file {path} is not readable JSON: nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, the hooks, int digit limits
        raise SparseposeError(f"targets file {path} is not readable JSON: {str(exc)[:200]}") from None
    items = data if isinstance(data, list) else [data]
    if not items or len(items) > MAX_TARGETS:
        raise SparseposeError(f"targets file {path} must hold 1..{MAX_TARGETS} targets, not {len(items)}")
    targets = [_target_from(item, f"targets file {path}, target {i}") for i, item in enumerate(items)]
    names = [t.name for t in targets]
    for name in names:
        if names.count(name) > 1:
            raise SparseposeError(f"targets file {path} names target {name!r} twice")
    return targets


def measured_on(board: str) -> str:
    """What a measurement on ``board`` is: the qemu machine, its core, and that it counts instructions."""
    b = build.board_info(board)
    return (
        f"qemu-system-arm -M {b.qemu_machine} -icount shift=0 ({b.core}, board {b.name}; "
        "instructions counted, not cycles)"
    )


def load_targets(targets_file: str | Path | None = None) -> dict[str, Target]:
    """The built-in targets plus those of ``targets_file`` (one object or a list of them); both
    through the same schema check (:func:`read_targets_file`)."""
    targets = {}
    for path in sorted(TARGETS_DIR.glob("*.json")):
        for t in read_targets_file(path):
            targets[t.name] = t
    if targets_file is not None:
        for t in read_targets_file(targets_file):
            targets[t.name] = t
    return targets


def get_target(name: str, targets_file: str | Path | None = None) -> Target:
    """A target by name, or ``--target FILE.json``: the one target that file holds."""
    if name.endswith(".json"):
        found = read_targets_file(name)
        if len(found) != 1:
            raise SparseposeError(
                f"--target {name} holds {len(found)} targets; give one, or pass the file as "
                f"--targets-file and the name as --target"
            )
        return found[0]
    targets = load_targets(targets_file)
    if name not in targets:
        raise SparseposeError(f"unknown target {name!r}; targets are: {', '.join(sorted(targets))}")
    return targets[name]


# --------------------------------------------------------------------------- measurement


def section_sizes(elf: Path) -> dict[str, int]:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].startswith(".") and parts[1].isdigit():
            sizes[parts[0]] = int(parts[1])
    return sizes


def symbol_sizes(elf: Path) -> dict[str, int]:
    out = subprocess.run(
        ["arm-none-eabi-nm", "-S", "--size-sort", str(elf)], capture_output=True, text=True, check=True
    ).stdout
    sizes = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 4:
            sizes[parts[3]] = int(parts[1], 16)
    return sizes


def stack_usage(obj_dir: Path) -> dict[str, int]:
    """``-fstack-usage`` per function of the library (``src/*.su``)."""
    usage = {}
    for su in sorted(Path(obj_dir).rglob("*.su")):
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 2 and parts[1].strip().isdigit():
                usage[parts[0].rsplit(":", 1)[-1]] = int(parts[1])
    return usage


def _vectors(im: golden.IntegerModel, frames: int, seed: int) -> np.ndarray:
    from sparsepose.core.body import SEGMENTS

    config = ",".join(SEGMENTS[i] for i in im.sensor_segments)
    return golden.sensors_from_world(im, synthetic.random_world(config, frames, seed=seed))


@dataclass
class Measurement:
    instructions_per_tick: float
    instructions: int  # per inference, max over the vectors
    half_instructions: dict[str, int]
    sections: dict[str, int]
    flash_bytes: int
    model_data_bytes: dict[str, int]  # per half + "shared"
    code_bytes: int
    ram: dict[str, int]
    stack_usage: dict[str, int]
    simd: bool
    board: str = DEFAULT_BOARD
    kernel: str = "portable C"  # the kernel variant the measured build ran (kernel_label)
    smooth_instructions: int = 0  # the stream output smoother with both filters, one frame (the slowest measured)
    smooth_bytes: int = 0  # sizeof(sp_smooth): its per-stream state, inside the measured RAM


def _portable(board: str, simd: bool) -> bool:
    """PORTABLE=1 for a target without the DSP extension measured on a core that has it (the board
    would otherwise run the SMLAD kernels); a core without DSP builds its own default kernels."""
    return not simd and build.board_info(board).isa in ("armv7em", "armv8m.main")


def kernel_label(board: str, portable: bool, ran_simd: bool) -> str:
    """The MLP kernel variant a measurement build ran: the DSP (SMLAD) loop, the ARMv6-M assembly
    that the Cortex-M0 boards build unless PORTABLE=1 (sources.mk ``SP_KERNEL_ASM_armv6m``), or the
    portable C."""
    if ran_simd:
        return "simd (SXTB16/SMLAD, 4 rows per pass)"
    if not portable and build.board_info(board).isa == "armv6m":
        return "ARMv6-M assembly (MULS, 4 rows per pass)"
    return "portable C"


def measure(
    model,
    simd: bool = True,
    frames: int = 4,
    seed: int = 0,
    work_dir: str | Path | None = None,
    k_max: int = golden.K_MAX_DEFAULT,
    board: str = DEFAULT_BOARD,
) -> Measurement:
    """Build APP=cycles for ``board``, run it under its qemu machine, read sizes; needs the ARM
    toolchain + qemu. ``simd=False`` on a DSP core builds the portable C kernels (PORTABLE=1)."""
    if not build.have_arm_toolchain():
        raise SparseposeError(
            "budget needs arm-none-eabi-gcc and qemu-system-arm "
            "(apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)"
        )
    im = golden.integer_model(model, k_max=k_max)
    tmp = tempfile.TemporaryDirectory(prefix="sparsepose-budget-") if work_dir is None else None
    root = Path(tmp.name) if tmp is not None else Path(str(work_dir))
    try:
        model_dir, build_dir = root / "model", root / "build"
        model_dir.mkdir(parents=True, exist_ok=True)
        for name, text in codegen.render(im, "sparsepose budget").items():
            (model_dir / name).write_text(text)
        (model_dir / "sp_golden_vectors.h").write_text(codegen.render_vectors(im, _vectors(im, frames, seed)))
        try:
            elf = build.make(board, "cycles", build_dir, model_dir, {"PORTABLE": 1} if _portable(board, simd) else {})
        except SparseposeError as exc:
            if "will not fit in region" in str(exc) or "overflowed by" in str(exc):
                raise SparseposeError(
                    f"the model's measurement firmware does not fit the flash/RAM of board {board} "
                    f"(the emulated {build.board_info(board).core} budget targets run on)"
                ) from None
            raise
        rc, out = build.run(board, elf)
        if rc != 0:
            raise SparseposeError(f"the measurement firmware failed on {board} (exit {rc}):\n{out}")
        return _parse(out, elf, build_dir, simd, board)
    finally:
        if tmp is not None:
            tmp.cleanup()


def _parse(out: str, elf: Path, build_dir: Path, simd: bool, board: str = DEFAULT_BOARD) -> Measurement:
    calib = infer = None
    ticks, halves, stack = [], {}, 0
    smooth: dict[str, str] = {}
    portable = _portable(board, simd)
    for line in out.splitlines():
        kv = build.parse_kv(line)
        if line.startswith("calib"):
            calib = kv
        elif line.startswith("infer"):
            infer = kv
            if int(kv["rc"]) == 0:
                ticks.append(int(kv["ticks"]))
        elif line.startswith("half"):
            halves[("upper", "lower")[int(kv["index"])]] = int(kv["ticks"])
        elif line.startswith("smooth"):
            smooth = kv
        elif line.startswith("stack"):
            stack = int(kv["used"])
            simd = simd and kv.get("simd", "1") == "1"  # what the build really ran (no DSP: portable C)
    if calib is None or infer is None or not ticks:
        raise SparseposeError(f"unexpected output of the measurement firmware:\n{out}")
    loop_ticks = int(calib["ticks"]) - int(calib["empty_ticks"])
    if loop_ticks <= 0:
        raise SparseposeError("SysTick did not advance over the calibration loop (is qemu run with -icount?)")
    ipt = int(calib["loop_instructions"]) / loop_ticks
    empty = int(calib["empty_ticks"])
    sections = section_sizes(elf)
    symbols = symbol_sizes(elf)
    data = {"upper": 0, "lower": 0, "shared": 0}
    for name, size in symbols.items():
        if name.startswith("spm_upper"):
            data["upper"] += size
        elif name.startswith("spm_lower"):
            data["lower"] += size
        elif name.startswith("spm_"):
            data["shared"] += size
    vectors = sum(size for name, size in symbols.items() if name.startswith("sp_gv_"))
    flash = sum(sections.get(s, 0) for s in FLASH_SECTIONS) - vectors
    model_bytes = sum(data.values())
    ram = {"data": sections.get(".data", 0), "bss": sections.get(".bss", 0), "stack": stack}
    return Measurement(
        instructions_per_tick=ipt,
        instructions=int(round((max(ticks) - empty) * ipt)),
        half_instructions={h: int(round((t - empty) * ipt)) for h, t in halves.items()},
        sections=sections,
        flash_bytes=flash,
        model_data_bytes=data,
        code_bytes=flash - model_bytes,
        ram=ram,
        stack_usage=stack_usage(build_dir / "obj" / "src"),
        simd=simd,
        board=board,
        kernel=kernel_label(board, portable, simd),
        smooth_instructions=int(round(max(0, int(smooth.get("ticks", 0)) - empty) * ipt)) if smooth else 0,
        smooth_bytes=int(smooth.get("bytes", 0)),
    )


# --------------------------------------------------------------------------- the report


def _entry(flash: int, ram: int, macs: int, instr: int, t: Target) -> dict:
    latency = instr * t.cycles_per_instruction / t.clock_hz * 1000.0
    frame_ms = 1000.0 / t.frame_hz
    return {
        "flash_bytes": int(flash),
        "ram_bytes": int(ram),
        "macs": int(macs),
        "instructions_per_inference": int(instr),
        "instructions_per_mac": round(instr / macs, 3) if macs else None,
        "latency_ms": round(latency, 4),
        "fits": bool(flash <= t.flash_bytes and ram <= t.ram_bytes and latency <= frame_ms),
    }


def report(model, target: Target, m: Measurement) -> dict:
    im = golden.integer_model(model)
    ram_total = sum(m.ram.values())
    learners = {}
    for h in im.halves:
        # the learners run one after the other in one image: code, workspace and stack are shared
        flash = m.model_data_bytes[h.half] + m.model_data_bytes["shared"] + m.code_bytes
        learners[h.half] = _entry(flash, ram_total, h.macs, m.half_instructions.get(h.half, 0), target)
    return {
        "model": {"hash": im.content_hash, "kind": im.kind, "config": im.config},
        "target": asdict(target),
        "measured_on": measured_on(m.board),
        "measured_board": m.board,
        "measured_core": build.board_info(m.board).core,
        "note": NOTE,
        "kernel": m.kernel,
        "instructions_per_tick": round(m.instructions_per_tick, 4),
        "learners": learners,
        "total": _entry(m.flash_bytes, ram_total, im.macs, m.instructions, target),
        "frame_ms": round(1000.0 / target.frame_hz, 3),
        "flash_sections": {k: v for k, v in m.sections.items() if k in FLASH_SECTIONS},
        "flash_model_data_bytes": sum(m.model_data_bytes.values()),
        "flash_model_data_by_half": m.model_data_bytes,
        "flash_code_bytes": m.code_bytes,
        "ram": m.ram,
        "stream_smoother": {  # both filters (--smooth-stages 2): added to every answered frame (docs/protocol.md 3.4)
            "instructions_per_frame": int(m.smooth_instructions),
            "latency_ms": round(m.smooth_instructions * target.cycles_per_instruction / target.clock_hz * 1000.0, 4),
            "state_bytes": int(m.smooth_bytes),
        },
        "stack_usage_bytes_per_function": m.stack_usage,
        "stack_bound_bytes": sum(m.stack_usage.values()),
    }


def format_report(r: dict) -> str:
    t = r["target"]
    lines = [
        f"model {r['model']['hash'][:16]} ({r['model']['kind']}, configuration {r['model']['config']}) "
        f"on {t['name']}: {t['description']}",
        f"measured on {r['measured_on']}; kernel: {r['kernel']}",
        f"  note: {r['note']} (here {t['cycles_per_instruction']} cycles/instruction at "
        f"{t['clock_hz'] / 1e6:g} MHz); {r['instructions_per_tick']:g} instructions per SysTick tick (calibrated)",
        "flash by section: " + ", ".join(f"{k} {v} B" for k, v in r["flash_sections"].items()),
        f"  model data {r['flash_model_data_bytes']} B (upper {r['flash_model_data_by_half']['upper']}, "
        f"lower {r['flash_model_data_by_half']['lower']}, shared {r['flash_model_data_by_half']['shared']}), "
        f"code and constants {r['flash_code_bytes']} B",
        f"RAM: data {r['ram']['data']} B, bss {r['ram']['bss']} B, stack {r['ram']['stack']} B measured "
        f"(-fstack-usage bound {r['stack_bound_bytes']} B)",
        f"{'':8}{'flash':>10}{'RAM':>9}{'MACs':>9}{'instr':>10}{'instr/MAC':>10}{'latency':>11}  fits "
        f"(flash {t['flash_bytes'] // 1024} KB, RAM {t['ram_bytes'] // 1024} KB, frame {r['frame_ms']:.2f} ms)",
    ]
    for name, e in list(r["learners"].items()) + [("total", r["total"])]:
        ipm = "-" if e["instructions_per_mac"] is None else f"{e['instructions_per_mac']:.3f}"
        lines.append(
            f"{name:8}{e['flash_bytes']:>10}{e['ram_bytes']:>9}{e['macs']:>9}"
            f"{e['instructions_per_inference']:>10}{ipm:>10}{e['latency_ms']:>9.3f}ms  "
            f"{'yes' if e['fits'] else 'NO'}"
        )
    sm = r.get("stream_smoother")
    if sm and sm["state_bytes"]:
        lines.append(
            f"stream smoother (stream --smooth-stages 2, both filters; one is half): "
            f"{sm['instructions_per_frame']} instructions per frame "
            f"({sm['latency_ms']:.3f} ms), state {sm['state_bytes']} B (in the RAM above)"
        )
    return "\n".join(lines)
