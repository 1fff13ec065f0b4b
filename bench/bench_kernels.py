"""Kernel figures per core and kernel variant: instructions per inference, per MAC and per prototype.

    python bench/bench_kernels.py [--json F]

Builds ``APP=cycles`` for configuration-D models with random parameters (``codegen.synthetic``:
the MLP 250/100 and an NNS with 1024 prototypes per half and k = 500; the instruction counts do
not depend on trained values, except the NNS's through which branch of the angle lookup runs) and
runs it under qemu ``-icount shift=0`` (docs/budget.md): the Cortex-M4 (``mps2-an386``) with the
assembly kernels, the ACLE-intrinsics kernels (``NO_ASM=1``) and the portable C ones
(``PORTABLE=1``), and the Cortex-M0 (``nrf51822``, ARMv6-M, portable C). Prints one row per
core/variant next to the figures before issue 15 (same command, commit e61a59d) and emlearn's
(docs/firmware.md), plus flash (``.text`` + ``.rodata`` + ``.data``) and RAM (``.bss`` + stack).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from sparsepose.codegen import budget, build, codegen, golden, synthetic

VARIANTS = (
    ("cortex-m4", "mps2-an386", {}, "asm"),
    ("cortex-m4", "mps2-an386", {"NO_ASM": 1}, "intrinsics"),
    ("cortex-m4", "mps2-an386", {"PORTABLE": 1}, "portable"),
    ("cortex-m0", "nrf51822", {}, "portable"),
)
#: instructions per inference before issue 15 (this command at commit e61a59d)
PREVIOUS = {
    ("mlp", "cortex-m4", "asm"): 99390,
    ("mlp", "cortex-m4", "intrinsics"): 136506,
    ("mlp", "cortex-m4", "portable"): 297970,
    ("mlp", "cortex-m0", "portable"): 609875,
    ("nns", "cortex-m4", "asm"): 715408,
    ("nns", "cortex-m4", "portable"): 755364,
    ("nns", "cortex-m0", "portable"): 1411562,
}
EMLEARN_MLP = 459194  # docs/firmware.md: emlearn 0.23.2 float MLP, same shape, Cortex-M4 with FPU


def _model_dir(root: Path, model) -> tuple[golden.IntegerModel, Path]:
    im = golden.integer_model(model)
    out = root / f"model_{model.kind}"
    out.mkdir(parents=True, exist_ok=True)
    for name, text in codegen.render(im, "bench_kernels").items():
        (out / name).write_text(text)
    (out / "sp_golden_vectors.h").write_text(codegen.render_vectors(im, budget._vectors(im, 4, 0)))
    return im, out


def _run(board: str, mdir: Path, options: dict, build_dir: Path) -> dict:
    elf = build.make(board, "cycles", build_dir, mdir, options)
    rc, out = build.run(board, elf)
    if rc != 0:
        raise SystemExit(f"error: the measurement firmware failed on {board} {options} (exit {rc}):\n{out}")
    m = budget._parse(out, elf, build_dir, simd=not options)
    return {
        "instructions": m.instructions,
        "halves": m.half_instructions,
        "flash_bytes": m.flash_bytes,
        "ram_bytes": m.ram["bss"] + m.ram["data"] + m.ram["stack"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", help="write the rows as JSON here")
    args = ap.parse_args(argv)
    if not build.have_arm_toolchain():
        print("error: needs arm-none-eabi-gcc and qemu-system-arm", file=sys.stderr)
        return 2
    models = {
        "mlp": synthetic.random_pose_model("mlp", hidden=(250, 100), seed=1),
        "nns": synthetic.random_pose_model("nns", n_prototypes=1024, k=500, seed=2),
    }
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-kernels-") as tmp:
        root = Path(tmp)
        for kind, model in models.items():
            im, mdir = _model_dir(root, model)
            protos = sum(h.proto_in.shape[0] for h in im.halves if h.proto_in is not None)
            for core, board, options, variant in VARIANTS:
                if kind == "nns" and variant == "intrinsics":
                    continue  # the NNS has no separate intrinsics loop
                r = _run(board, mdir, options, root / f"{kind}_{board}_{variant}")
                prev = PREVIOUS.get((kind, core, variant))
                rows.append(
                    {
                        "model": kind,
                        "core": core,
                        "board": board,
                        "variant": variant,
                        "instructions": r["instructions"],
                        "previous": prev,
                        "per_mac": round(r["instructions"] / im.macs, 3) if kind == "mlp" else None,
                        "per_prototype": round(r["instructions"] / protos, 1) if kind == "nns" else None,
                        "emlearn": EMLEARN_MLP if kind == "mlp" and core == "cortex-m4" else None,
                        "flash_bytes": r["flash_bytes"],
                        "ram_bytes": r["ram_bytes"],
                    }
                )
    print(
        f"{'model':6}{'core':11}{'variant':12}{'instr':>10}{'before':>10}{'/MAC':>8}{'/proto':>8}"
        f"{'emlearn':>10}{'flash':>9}{'RAM':>7}"
    )
    for r in rows:
        print(
            f"{r['model']:6}{r['core']:11}{r['variant']:12}{r['instructions']:>10}{r['previous'] or '-':>10}"
            f"{r['per_mac'] or '-':>8}{r['per_prototype'] or '-':>8}{r['emlearn'] or '-':>10}"
            f"{r['flash_bytes']:>9}{r['ram_bytes']:>7}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
