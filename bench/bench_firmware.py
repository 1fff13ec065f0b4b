"""Firmware figures: quantised vs float error, flash/RAM/instructions, and emlearn side by side.

    python bench/bench_firmware.py [--data DATASET.npz] [--minutes 1.5] [--max-seconds 90] [--out F.json]

1. Accuracy: trains the configuration-D MLP (250/100, QAT) and NNS (1024 prototypes per half) on all
   but one subject (``--data``: a dataset made by ``sparsepose data import``, e.g. real recordings;
   default the synthetic generator), then compares the golden integer model (bit-exact with the
   firmware) with the float ``PoseModel.predict`` on the held-out subject: output quaternion angle
   difference (estimated segments) and the increase of the mean joint position error.
2. Budget: both models built for the Cortex-M4 (``sparsepose budget`` measurement under qemu).
3. emlearn: the same MLP shape and weights through emlearn's generated float C (ReLU hidden
   activations, emlearn has no hardtanh; compiled with the FPU) on the same board and measurement:
   instructions, flash and RAM as ratios in one process run.

    python bench/bench_firmware.py --per-core [--out F.json]

4. Per core (the docs/budget.md table): the configuration-D MLP (250/100) and NNS (1024 prototypes per
   half, k = 500) with random weights of the real shapes (instruction counts depend on the shapes, not
   the values), measured on the emulated board of each core: nrf51822 (Cortex-M0), mps2-an385 (M3),
   mps2-an386 and stm32f405 (M4), mps2-an500 (M7), mps2-an505 (M33).

    python bench/bench_firmware.py --kernels [--out F.json]

5. Kernels (the docs/budget.md "Kernels per core" table, bench/bench_kernels.py): every core's board
   (nrf51822, mps2-an385, -an386, -an500, -an505) x kernel variant (portable C, ACLE intrinsics where
   the core has the DSP extension, the hand-written assembly where the ISA has it) for the same two
   models: instructions per inference, per MAC / per prototype, flash and RAM, each next to the
   figure at commit 595519f, and emlearn's float MLP of the same shape (measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from sparsepose.codegen import budget, build, golden
from sparsepose.core import kinematics
from sparsepose.core.body import SEGMENT_INDEX, sensor_configuration


def load_data(args):
    if args.data:
        from sparsepose.core.dataset import load

        return load(args.data)
    from sparsepose.trainer.data import synth

    return synth.generate(subjects=args.subjects, minutes=args.minutes, rate=60.0, seed=args.seed)


def split(ds, test_subject: int):
    fs = ds.frame_subject()
    return np.flatnonzero(fs == test_subject), ds.subjects[test_subject]


def accuracy(model, ds, frames: np.ndarray, subject: int) -> dict:
    im = golden.integer_model(model)
    world = ds.quat[frames]
    ref = model.predict(world)
    pose = golden.infer(im, golden.sensors_from_world(im, world)).astype(np.float64) / golden.Q_ONE
    est = [SEGMENT_INDEX[s] for h in model.halves.values() for s in h.layout.outputs]
    ang = golden.angle_deg(pose[:, est], ref[:, est])
    truth = np.asarray(world, dtype=np.float64)
    truth = truth / np.linalg.norm(truth, axis=-1, keepdims=True)
    from sparsepose.core import quaternion as qt

    truth_rel = qt.relative(truth[:, :1], truth)
    off, ends = ds.offsets[subject], ds.ends[subject]
    p_true = kinematics.joint_positions(truth_rel, off, ends)
    p_float = kinematics.joint_positions(ref, off, ends)
    p_int = kinematics.joint_positions(pose, off, ends)
    e_float = np.linalg.norm(p_float - p_true, axis=-1).mean() * 100
    e_int = np.linalg.norm(p_int - p_true, axis=-1).mean() * 100
    return {
        "frames": int(len(frames)),
        "angle_diff_mean_deg": float(ang.mean()),
        "angle_diff_p99_deg": float(np.percentile(ang, 99)),
        "angle_diff_max_deg": float(ang.max()),
        "joint_error_float_cm": float(e_float),
        "joint_error_integer_cm": float(e_int),
        "joint_error_increase_cm": float(e_int - e_float),
    }


def emlearn_measure(model, work: Path) -> dict:
    import emlearn
    import emlearn.net as en

    parts = ["#ifndef EMLEARN_MODEL_H", "#define EMLEARN_MODEL_H"]
    for name in ("upper", "lower"):
        layers = model.halves[name].layers
        acts = ["relu" if layer.hidden else "identity" for layer in layers]
        code = en.c_generate_net_loadable(
            acts,
            [layer.weight.T.astype(np.float32) for layer in layers],
            [layer.bias.astype(np.float32) for layer in layers],
            name,
        )
        parts.append(f"#define EMB_{name.upper()}_IN {layers[0].weight.shape[1]}")
        parts.append(f"#define EMB_{name.upper()}_OUT {layers[-1].weight.shape[0]}")
        parts.append(code)
    parts.append("#endif")
    (work / "eml").mkdir(parents=True, exist_ok=True)
    (work / "eml" / "emlearn_model.h").write_text("\n".join(parts))
    elf = build.make(
        "mps2-an386",
        "emlearn_bench",
        work / "eml_build",
        None,
        {"EMLEARN_DIR": work / "eml", "EMLEARN_INCLUDE": emlearn.includedir},
    )
    rc, out = build.run("mps2-an386", elf)
    if rc != 0:
        raise SystemExit(f"emlearn benchmark failed:\n{out}")
    m = budget._parse(out.replace("infer index", "infer index"), elf, work / "eml_build", simd=False)
    return {
        "instructions_per_inference": m.instructions,
        "flash_bytes": m.flash_bytes,
        "ram_bytes": sum(m.ram.values()),
        "ram": m.ram,
    }


def kernel_name(isa: str, simd: bool) -> str:
    """What the default build of a board runs (sources.mk: SP_KERNEL_ASM_<isa>)."""
    if simd:
        return "SIMD + asm"
    return "ARMv6-M asm" if isa == "armv6m" else "portable C"


PER_CORE_BOARDS = ("nrf51822", "mps2-an385", "mps2-an386", "stm32f405", "mps2-an500", "mps2-an505")


def per_core(out: str | None) -> int:
    """Measure the configuration-D MLP and a 1024-prototype NNS on every core's board; print a table."""
    from sparsepose.codegen import synthetic
    from sparsepose.core.errors import SparseposeError

    models = {
        "mlp": synthetic.random_pose_model("mlp", config="D", hidden=(250, 100), seed=1),
        "nns": synthetic.random_pose_model("nns", config="D", n_prototypes=1024, k=500, seed=2),
    }
    rows = []
    for board in PER_CORE_BOARDS:
        info = build.board_info(board)
        for kind, model in models.items():
            row = {"board": board, "core": info.core, "model": kind, "measured_on": budget.measured_on(board)}
            try:
                m = budget.measure(model, simd=True, board=board)
            except SparseposeError as exc:
                row["error"] = str(exc).splitlines()[0]
            else:
                macs = golden.integer_model(model).macs
                row.update(
                    instructions=m.instructions,
                    macs=macs,
                    instructions_per_mac=round(m.instructions / macs, 3),
                    flash_bytes=m.flash_bytes,
                    ram_bytes=sum(m.ram.values()),
                    stack_bytes=m.ram["stack"],
                    kernel=kernel_name(info.isa, m.simd),
                )
            rows.append(row)
            print(json.dumps(row), flush=True)
    print("\n| core | board | learner | kernel | instructions | instr/MAC | flash B | RAM B |")
    print("|---|---|---|---|---:|---:|---:|---:|")
    for r in rows:
        if "error" in r:
            print(f"| {r['core']} | {r['board']} | {r['model']} | - | does not fit: {r['error']} | | | |")
        else:
            print(
                f"| {r['core']} | {r['board']} | {r['model']} | {r['kernel']} | {r['instructions']} | "
                f"{r['instructions_per_mac']} | {r['flash_bytes']} | {r['ram_bytes']} |"
            )
    if out:
        Path(out).write_text(
            json.dumps({"command": "python bench/bench_firmware.py --per-core", "rows": rows}, indent=2)
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", help="dataset file (default: synthetic generator)")
    ap.add_argument("--subjects", type=int, default=4)
    ap.add_argument("--minutes", type=float, default=1.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-seconds", type=float, default=90.0, help="MLP training time per half")
    ap.add_argument("--out", help="write the results as JSON here")
    ap.add_argument("--per-core", action="store_true", help="only the per-core table (4. above)")
    ap.add_argument("--kernels", action="store_true", help="only the core x kernel variant table (5. above)")
    args = ap.parse_args(argv)
    if not build.have_arm_toolchain():
        print("needs arm-none-eabi-gcc and qemu-system-arm", file=sys.stderr)
        return 2
    if args.per_core:
        return per_core(args.out)
    if args.kernels:
        import bench_kernels

        return bench_kernels.main(["--json", args.out] if args.out else [])
    from sparsepose.trainer.models import train as tr

    t0 = time.perf_counter()
    ds = load_data(args)
    test = len(ds.subjects) - 1
    frames, test_name = split(ds, test)
    cfg = sensor_configuration("D")
    results: dict = {
        "command": "python bench/bench_firmware.py " + " ".join(argv or sys.argv[1:]),
        "data": args.data or f"synthetic: {args.subjects} subjects x {args.minutes} min at 60 Hz",
        "held_out_subject": test_name,
        "models": {},
    }
    models = {
        "mlp": tr.TrainOptions(
            kind="mlp",
            hidden=(250, 100),
            pelvis_inclination=True,
            exclude_subjects=(test_name,),
            max_seconds=args.max_seconds,
            seed=args.seed,
        ),
        "nns": tr.TrainOptions(
            kind="nns", prototypes=1024, pelvis_inclination=True, exclude_subjects=(test_name,), seed=args.seed
        ),
    }
    target = budget.get_target("cortex-m4-64mhz")
    trained = {}
    for kind, opts in models.items():
        model = tr.train(ds, cfg, opts)
        trained[kind] = model
        acc = accuracy(model, ds, frames[:: max(1, len(frames) // 2000)], test)
        rep = budget.report(model, target, budget.measure(model))
        results["models"][kind] = {"accuracy": acc, "budget": rep, "k": model.halves["upper"].k}
        print(f"{kind}: {json.dumps(acc)}")
        print(budget.format_report(rep))
    with tempfile.TemporaryDirectory() as tmp:
        eml = emlearn_measure(trained["mlp"], Path(tmp))
    ours = results["models"]["mlp"]["budget"]["total"]
    results["emlearn"] = {
        **eml,
        "ratio_instructions": eml["instructions_per_inference"] / ours["instructions_per_inference"],
        "ratio_flash": eml["flash_bytes"] / ours["flash_bytes"],
        "ratio_ram": eml["ram_bytes"] / ours["ram_bytes"],
        "instructions_per_mac": eml["instructions_per_inference"] / ours["macs"],
    }
    print("emlearn:", json.dumps(results["emlearn"]))
    results["seconds"] = time.perf_counter() - t0
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
