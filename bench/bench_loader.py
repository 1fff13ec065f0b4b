"""The model loader's cost on a board: flash, RAM, stack, and instructions of sp_image_load + self-test.

    python bench/bench_loader.py --model M.spz [--target mps2-an386] [--vectors 20] [--json]

Builds ``firmware/app/imagecheck`` for ``--target`` with ``M`` as its factory model (so the workspace
fits it), writes ``M``'s model image (``codegen/image.py``) and ``--vectors`` golden test vectors
into flash slot A of the qemu board's PSRAM store (qemu's generic loader), and runs it under the
board's ``-icount shift=0`` (docs/budget.md: the calibration loop turns SysTick ticks into
instructions). Flash is every input section of ``sp_image.o`` that the link keeps (the ``.map``),
RAM is ``sizeof(sp_loaded_model)`` (the static a caller holds per loaded model; ``nm -S``) plus the
active-model pointer, stack is ``-fstack-usage`` of the loader's functions.
"""

from __future__ import annotations

import argparse
import json
import re
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sparsepose.codegen import build, golden, image
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import load_model

SLOT, PAGE, PSRAM, FLASH_MARK = 256 * 1024, 4096, 0x21000000, 0x53504631


def test_vectors(im: golden.IntegerModel, n: int) -> bytes:
    """The imagecheck vector block: "SPTV", u32 n, n valid inputs, the golden model's poses."""
    rng = np.random.default_rng(1)
    got = np.zeros((0, len(im.sensor_segments), 4), dtype=np.int16)
    while len(got) < n:
        s = golden.sensors_from_world(im, rng.normal(size=(n, len(im.sensor_segments), 4)))
        got = np.concatenate([got, s[golden.validate(s.astype(np.int64)) == golden.SP_OK]])
    inputs = got[:n].astype(np.int16)
    poses = golden.infer(im, inputs.astype(np.int64)).astype("<i2")
    return b"SPTV" + struct.pack("<I", n) + inputs.astype("<i2").tobytes() + poses.tobytes()


def map_bytes(map_file: Path, obj: str) -> dict[str, int]:
    """Bytes per output kind (text / rodata / data / bss) of the input sections of ``obj`` the link kept."""
    text = map_file.read_text()
    kept = text[text.index("Linker script and memory map") :]
    sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for m in re.finditer(r"^ \.(text|rodata|data|bss)(\S*)\s+0x[0-9a-f]+\s+0x([0-9a-f]+)\s+(\S+)$", kept, re.M):
        if m.group(4).endswith(obj):
            sizes[m.group(1)] += int(m.group(3), 16)
    return sizes


def symbol_size(elf: Path, name: str) -> int:
    out = subprocess.run([f"{build.CROSS_PREFIX}nm", "-S", str(elf)], capture_output=True, text=True, check=True)
    for line in out.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == name:
            return int(parts[1], 16)
    raise SparseposeError(f"{elf} has no symbol {name}")


def stack_usage(obj_dir: Path, source: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for su in obj_dir.rglob(f"{source}.su"):
        for line in su.read_text().splitlines():
            where, size, _kind = line.split("\t")
            out[where.rsplit(":", 1)[-1]] = int(size)
    return out


def measure(model: Path, target: str, n_vectors: int, work: Path) -> dict:
    from sparsepose.host import emulator

    im = golden.integer_model(load_model(model))
    model_dir = emulator.codegen_model(model, work / "gen")
    elf = build.make(target, "imagecheck", work / "build", model_dir=model_dir)
    img = image.build_image(im)
    blob = img + b"\0" * ((-len(img)) % 8) + test_vectors(im, n_vectors)
    if len(blob) > SLOT:
        raise SparseposeError(f"image + vectors ({len(blob)} bytes) do not fit a {SLOT}-byte slot")
    region = struct.pack("<I", FLASH_MARK) + b"\0" * (PAGE - 4) + blob + b"\xff" * (2 * SLOT - len(blob))
    (work / "psram.bin").write_bytes(region)
    cmd = build.qemu_command(build.board_info(target), elf)
    cmd += ["-device", f"loader,file={work / 'psram.bin'},addr={PSRAM:#x},force-raw=on"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    lines = {
        ln.split()[0] + (" " + ln.split()[1] if ln.startswith(("slot", "vectors")) else ""): ln
        for ln in res.stdout.splitlines()
        if ln.strip()
    }
    if res.returncode != 0 or "slot A" not in lines:
        raise SparseposeError(f"imagecheck failed on {target} (exit {res.returncode}):\n{res.stdout}{res.stderr}")
    calib = build.parse_kv(lines["calib"])
    per_tick = int(calib["loop_instructions"]) / (int(calib["ticks"]) - int(calib["empty_ticks"]))
    slot = build.parse_kv(lines["slot A"])
    vec = build.parse_kv(lines["vectors A"])
    if slot["load"] != "0/0" or slot["selftest"] != "0/0" or vec["mismatches"] != "0":
        raise SparseposeError(f"the image did not load and run bit-exact:\n{res.stdout}")
    stack = stack_usage(work / "build" / "obj", "sp_image")
    return {
        "model": str(model),
        "model_hash": im.content_hash,
        "kind": im.kind,
        "image_bytes": len(img),
        "target": target,
        "measured_on": " ".join(str(c) for c in cmd if c != str(elf)),
        "instructions_per_tick": round(per_tick, 3),
        "load_instructions": round(int(slot["load_ticks"]) * per_tick),
        "selftest_instructions": round(int(slot["selftest_ticks"]) * per_tick),
        "selftest_vectors": image.SELFTEST_VECTORS,
        "vectors_bit_exact": int(vec["count"]),
        "flash_bytes": map_bytes(Path(str(elf)[: -len(".elf")] + ".map"), "sp_image.o"),
        "ram_bytes_per_loaded_model": symbol_size(elf, "models") // 2,
        "stack_bytes": {f: stack[f] for f in ("sp_image_check_header", "sp_image_load", "sp_image_selftest")},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, type=Path)
    p.add_argument("--target", default="mps2-an386")
    p.add_argument("--vectors", type=int, default=20)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        with tempfile.TemporaryDirectory(prefix="bench-loader-") as tmp:
            r = measure(args.model, args.target, args.vectors, Path(tmp))
    except (SparseposeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        f = r["flash_bytes"]
        print(
            f"{r['kind']} image {r['image_bytes']} B on {r['target']}: sp_image_load {r['load_instructions']} "
            f"instructions, self-test ({r['selftest_vectors']} vectors) {r['selftest_instructions']}; "
            f"flash text {f['text']} + rodata {f['rodata']} B, RAM {r['ram_bytes_per_loaded_model']} B per "
            f"loaded model, stack {r['stack_bytes']}; {r['vectors_bit_exact']} vectors bit-exact"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
