"""Kernel figures per core and kernel variant: instructions per inference, per MAC and per prototype.

    python bench/bench_kernels.py [--json F] [--firmware DIR] [--no-emlearn]
    python bench/bench_firmware.py --kernels [...]          (the same table)

Builds ``APP=cycles`` for configuration-D models with random parameters (``codegen.synthetic``:
the MLP 250/100, 63 200 MACs for both halves, and an NNS with 1024 prototypes per half and
k = 500; the instruction counts depend on the shapes, not on trained values, except the NNS's
through which branch of the angle lookup runs) and runs it under qemu ``-icount shift=0``
(docs/budget.md) on the emulated board of every core, in every kernel variant the core has:

    portable     PORTABLE=1: the plain C kernels (every core)
    intrinsics   NO_ASM=1: the C kernels with ACLE SIMD intrinsics (cores with the DSP extension)
    assembly     the default build with the ISA's hand-written loops (sources.mk SP_KERNEL_ASM_<isa>)

One row per model/core/variant: instructions per ``sp_infer`` (both halves, max over 4 frames),
per MAC (MLP) or per prototype (NNS), flash (``.text`` + ``.rodata`` + ``.data``, without the
app's test vectors) and RAM (``.data`` + ``.bss`` + measured stack), next to the figures before
(``BEFORE``: this command with ``--firmware`` pointing at the firmware of commit 595519f) as the
ratio now/before, and for the MLP emlearn's generated float C on the same shape
(``firmware/app/emlearn_bench``, Cortex-M4 with the FPU, measured in the same run when the
``emlearn`` package is installed, else the figure of docs/firmware.md).

``--profile nns BOARD VARIANT`` (e.g. ``--profile nns nrf51822 assembly``) runs that one NNS image
under qemu with ``-singlestep -d exec`` (one log line per executed instruction) and prints the
instructions per function divided by the 5 inferences the cycles app runs (4 frames, then the two
halves once): where an inference's instructions go. The MLP's split is the per-layer table.

``--firmware DIR`` builds another firmware tree (e.g. ``git archive 595519f firmware sparsepose
codegen host | tar -x -C /tmp/old`` then ``--firmware /tmp/old/firmware``): how ``BEFORE`` was
measured.
"""

from __future__ import annotations

import argparse
import bisect
import collections
import json
import re
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from sparsepose.codegen import budget, build, codegen, golden, synthetic
from sparsepose.core.errors import SparseposeError

#: (core, board, variant, make options): the emulated board of each core, the variants it has
VARIANTS: tuple[tuple[str, str, str, dict], ...] = (
    ("cortex-m0", "nrf51822", "assembly", {}),
    ("cortex-m0", "nrf51822", "portable", {"PORTABLE": 1}),
    ("cortex-m3", "mps2-an385", "portable", {}),
    ("cortex-m4", "mps2-an386", "assembly", {}),
    ("cortex-m4", "mps2-an386", "intrinsics", {"NO_ASM": 1}),
    ("cortex-m4", "mps2-an386", "portable", {"PORTABLE": 1}),
    ("cortex-m7", "mps2-an500", "assembly", {}),
    ("cortex-m7", "mps2-an500", "intrinsics", {"NO_ASM": 1}),
    ("cortex-m7", "mps2-an500", "portable", {"PORTABLE": 1}),
    ("cortex-m33", "mps2-an505", "assembly", {}),
    ("cortex-m33", "mps2-an505", "intrinsics", {"NO_ASM": 1}),
    ("cortex-m33", "mps2-an505", "portable", {"PORTABLE": 1}),
)
#: (instructions per inference, flash B, RAM B) at commit 595519f: this command with --firmware at
#: that commit (1 min 48 s on 2 cores). The Cortex-M0 had no assembly then: its default build, the
#: "assembly" row's key, ran the portable C kernels.
BEFORE: dict[tuple[str, str, str], tuple[int, int, int]] = {
    ("mlp", "nrf51822", "assembly"): (609875, 78812, 3336),
    ("mlp", "nrf51822", "portable"): (609875, 78812, 3336),
    ("mlp", "mps2-an385", "portable"): (297930, 77532, 3252),
    ("mlp", "mps2-an386", "assembly"): (90631, 78808, 3296),
    ("mlp", "mps2-an386", "intrinsics"): (136506, 77912, 3260),
    ("mlp", "mps2-an386", "portable"): (297970, 77784, 3252),
    ("mlp", "mps2-an500", "assembly"): (90631, 78872, 3296),
    ("mlp", "mps2-an500", "intrinsics"): (133747, 77912, 3260),
    ("mlp", "mps2-an500", "portable"): (297970, 77848, 3252),
    ("mlp", "mps2-an505", "assembly"): (90600, 78576, 3296),
    ("mlp", "mps2-an505", "intrinsics"): (136500, 77680, 3260),
    ("mlp", "mps2-an505", "portable"): (297900, 77584, 3252),
    ("nns", "nrf51822", "assembly"): (1304812, 205488, 8372),
    ("nns", "nrf51822", "portable"): (1304812, 205488, 8372),
    ("nns", "mps2-an385", "portable"): (695970, 204228, 8332),
    ("nns", "mps2-an386", "assembly"): (400200, 205500, 8372),
    ("nns", "mps2-an386", "intrinsics"): (597540, 204604, 8336),
    ("nns", "mps2-an386", "portable"): (674173, 204476, 8336),
    ("nns", "mps2-an500", "assembly"): (401200, 205564, 8372),
    ("nns", "mps2-an500", "intrinsics"): (594421, 204668, 8328),
    ("nns", "mps2-an500", "portable"): (684932, 204540, 8328),
    ("nns", "mps2-an505", "assembly"): (397200, 205272, 8372),
    ("nns", "mps2-an505", "intrinsics"): (583550, 204376, 8332),
    ("nns", "mps2-an505", "portable"): (691950, 204280, 8332),
}
#: docs/firmware.md: emlearn 0.23.2 float MLP, same shape, Cortex-M4 (mps2-an386) with the FPU
EMLEARN_MLP_DOC = 459194
EMLEARN_BOARD = "mps2-an386"


@dataclass
class Row:
    model: str
    core: str
    board: str
    variant: str
    instructions: int
    before: int | None  # instructions at commit 595519f
    ratio: float | None  # instructions now / before
    per_mac: float | None
    per_prototype: float | None
    flash_bytes: int
    ram_bytes: int
    flash_ratio: float | None  # now / before
    ram_ratio: float | None
    layers: list[dict]  # MLP: per dense layer {half, index, macs, instructions}


def models() -> dict:
    """The two measured models (random parameters of the configuration-D shapes)."""
    return {
        "mlp": synthetic.random_pose_model("mlp", config="D", hidden=(250, 100), seed=1),
        "nns": synthetic.random_pose_model("nns", config="D", n_prototypes=1024, k=500, seed=2),
    }


def model_dir(root: Path, model) -> tuple[golden.IntegerModel, Path]:
    """Generate the model's C headers and 4 measurement frames into ``root/model_<kind>``."""
    im = golden.integer_model(model)
    out = root / f"model_{model.kind}"
    out.mkdir(parents=True, exist_ok=True)
    for name, text in codegen.render(im, "bench_kernels").items():
        (out / name).write_text(text)
    (out / "sp_golden_vectors.h").write_text(codegen.render_vectors(im, budget._vectors(im, 4, 0)))
    return im, out


def measure(board: str, mdir: Path, options: dict, build_dir: Path) -> tuple[budget.Measurement, list[dict]]:
    """Build ``APP=cycles`` with ``options`` and measure it on ``board``; with the MLP's per-layer
    figures (the app's ``layer`` lines: 8 repetitions of one ``sp_dense``)."""
    elf = build.make(board, "cycles", build_dir, mdir, options)
    rc, out = build.run(board, elf)
    if rc != 0:
        raise SparseposeError(f"the measurement firmware failed on {board} {options} (exit {rc}):\n{out}")
    m = budget._parse(out, elf, build_dir, simd="PORTABLE" not in options, board=board)
    layers = []
    for line in out.splitlines():
        if line.startswith("layer"):
            kv = build.parse_kv(line)
            instr = int(kv["ticks_x8"]) * m.instructions_per_tick / 8
            layers.append(
                {
                    "half": int(kv["half"]),
                    "index": int(kv["index"]),
                    "macs": int(kv["macs"]),
                    "instructions": round(instr),
                }
            )
    return m, layers


def emlearn_instructions(model, work: Path) -> tuple[int, str]:
    """emlearn's float MLP of the same shape and weights on the Cortex-M4 (bench_firmware's build);
    the documented figure when the emlearn package is not installed."""
    try:
        import emlearn  # noqa: F401
    except ImportError:
        return EMLEARN_MLP_DOC, "docs/firmware.md (emlearn not installed)"
    from bench_firmware import emlearn_measure

    return emlearn_measure(model, work)["instructions_per_inference"], "measured in this run"


def run(firmware: Path | None = None, with_emlearn: bool = True, log=print) -> dict:
    """Every model × core × variant; returns {"rows": [...], "emlearn": {...}}."""
    if firmware is not None:
        build.FIRMWARE_DIR = Path(firmware).resolve()
    available = set(build.boards())
    rows: list[Row] = []
    result: dict = {"command": "python bench/bench_firmware.py --kernels", "rows": rows}
    with tempfile.TemporaryDirectory(prefix="bench-kernels-") as tmp:
        root = Path(tmp)
        for kind, model in models().items():
            im, mdir = model_dir(root, model)
            protos = sum(h.proto_in.shape[0] for h in im.halves if h.proto_in is not None)
            for core, board, variant, options in VARIANTS:
                if board not in available:
                    continue
                m, layers = measure(board, mdir, options, root / f"{kind}_{board}_{variant}")
                before, flash0, ram0 = BEFORE.get((kind, board, variant), (0, 0, 0))
                ram = m.ram["bss"] + m.ram["data"] + m.ram["stack"]
                row = Row(
                    model=kind,
                    core=core,
                    board=board,
                    variant=variant,
                    instructions=m.instructions,
                    before=before or None,
                    ratio=round(m.instructions / before, 3) if before else None,
                    per_mac=round(m.instructions / im.macs, 3) if kind == "mlp" else None,
                    per_prototype=round(m.instructions / protos, 1) if kind == "nns" else None,
                    flash_bytes=m.flash_bytes,
                    ram_bytes=ram,
                    flash_ratio=round(m.flash_bytes / flash0, 3) if flash0 else None,
                    ram_ratio=round(ram / ram0, 3) if ram0 else None,
                    layers=layers,
                )
                rows.append(row)
                log(json.dumps(asdict(row)))
            if kind == "mlp" and with_emlearn:
                n, source = emlearn_instructions(model, root / "emlearn")
                result["emlearn"] = {"instructions": n, "per_mac": round(n / im.macs, 3), "source": source}
    return result


def _n(x: int) -> str:
    """12 345 (thin grouping, as the docs write numbers)."""
    return f"{x:,}".replace(",", " ")


def format_table(result: dict) -> str:
    """The markdown table of docs/budget.md; emlearn / this only where emlearn ran (mps2-an386)."""
    eml = result.get("emlearn")
    lines = [
        "| model | core | board | kernel | instructions | before | now/before | per MAC / per prototype "
        "| flash B (now/before) | RAM B (now/before) | emlearn / this |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        per = f"{r.per_mac:.3f}" if r.model == "mlp" else f"{r.per_prototype:.1f}"
        vs = (
            f"{eml['instructions'] / r.instructions:.2f}x"
            if eml and r.model == "mlp" and r.board == EMLEARN_BOARD
            else "-"
        )
        lines.append(
            f"| {r.model.upper()} | {r.core} | {r.board} | {r.variant} | {_n(r.instructions)} | "
            f"{_n(r.before) if r.before else '-'} | {r.ratio if r.ratio else '-'} | {per} | "
            f"{_n(r.flash_bytes)} ({r.flash_ratio}) | {_n(r.ram_bytes)} ({r.ram_ratio}) | {vs} |"
        )
    mlp = [r for r in result["rows"] if r.model == "mlp" and r.layers]
    if mlp:
        first = [lay for lay in mlp[0].layers if lay["half"] == 0]
        head = " | ".join(f"upper {lay['macs']} MACs" for lay in first)
        lines += ["", f"| MLP instructions/MAC per layer (upper half) | {head} |", "|---|" + "---:|" * len(first)]
        for r in mlp:
            cells = " | ".join(f"{lay['instructions'] / lay['macs']:.2f}" for lay in r.layers if lay["half"] == 0)
            lines.append(f"| {r.board} {r.variant} | {cells} |")
    if eml:
        lines.append(
            f"\nemlearn 0.23.2, same MLP shape, float on the Cortex-M4 ({EMLEARN_BOARD}) with the FPU: "
            f"{_n(eml['instructions'])} instructions, {eml['per_mac']}/MAC ({eml['source']})"
        )
    return "\n".join(lines)


#: the inferences APP=cycles runs with an NNS: 4 frames, then each half once
PROFILE_INFERENCES = 5


def profile(kind: str, board: str, variant: str, log=print) -> dict[str, int]:
    """Instructions per function of one cycles image, per inference (see --profile)."""
    options = next((o for c, b, v, o in VARIANTS if b == board and v == variant), None)
    if options is None:
        raise SparseposeError(f"no variant {variant!r} on board {board!r} (VARIANTS: {[v[1:3] for v in VARIANTS]})")
    with tempfile.TemporaryDirectory(prefix="bench-kernels-profile-") as tmp:
        root = Path(tmp)
        _, mdir = model_dir(root, models()[kind])
        elf = build.make(board, "cycles", root / "build", mdir, options)
        syms = []
        nm = subprocess.run(
            ["arm-none-eabi-nm", "-n", "-S", "--defined-only", str(elf)], capture_output=True, text=True
        )
        for line in nm.stdout.splitlines():
            f = line.split()
            if len(f) >= 4 and f[2] in "tTwW":
                syms.append((int(f[0], 16), int(f[1], 16), f[3]))
        syms.sort()
        starts = [a for a, _, _ in syms]
        logfile = root / "exec.log"
        cmd = [*build.qemu_command(board, elf, serial="null"), "-singlestep", "-d", "exec", "-D", str(logfile)]
        subprocess.run(cmd, capture_output=True, timeout=900, check=False)
        pc_re = re.compile(r"\[[0-9a-f]+/([0-9a-f]+)/")
        counts: collections.Counter[str] = collections.Counter()
        with open(logfile) as fh:
            for line in fh:
                m = pc_re.search(line)
                if not m:
                    continue
                pc = int(m.group(1), 16)
                i = bisect.bisect_right(starts, pc) - 1
                inside = i >= 0 and pc < syms[i][0] + max(syms[i][1], 2)
                counts[syms[i][2] if inside else "?"] += 1
    counts.pop("sp_port_known_loop", None)  # the cycle counter's calibration loop, run once
    per = {name: n // PROFILE_INFERENCES for name, n in counts.most_common()}
    for name, n in per.items():
        if n >= 500:
            log(f"{n:>10}  {name}")
    return per


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the rows as JSON here")
    ap.add_argument("--firmware", help="build this firmware tree instead of the repository's (how BEFORE was measured)")
    ap.add_argument("--no-emlearn", action="store_true", help="skip the emlearn build")
    ap.add_argument("--profile", nargs=3, metavar=("KIND", "BOARD", "VARIANT"), help="instructions per function")
    args = ap.parse_args(argv)
    if not build.have_arm_toolchain():
        print("error: needs arm-none-eabi-gcc and qemu-system-arm", file=sys.stderr)
        return 2
    if args.firmware and not (Path(args.firmware) / "Makefile").is_file():
        print(f"error: --firmware {args.firmware}: no Makefile there", file=sys.stderr)
        return 2
    if args.firmware:
        build.FIRMWARE_DIR = Path(args.firmware).resolve()
    if args.profile:
        if args.profile[0] != "nns":
            print(
                f"error: --profile KIND: nns only, not {args.profile[0]!r} (the MLP's per-layer figures "
                "are in the table: the cycles app repeats each layer, so a per-function split would mislead)",
                file=sys.stderr,
            )
            return 2
        try:
            profile(*args.profile)
        except SparseposeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return 0
    try:
        result = run(with_emlearn=not args.no_emlearn)
    except SparseposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(result))
    if args.json:
        out = {**result, "rows": [asdict(r) for r in result["rows"]]}
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
