"""Cost of the update machinery's Ed25519 check (SUPERCOP ref via firmware/third_party/fetch.sh),
and (``--transfer``) the time of a whole model update over each link.

    python3 bench/bench_update.py [--target mps2-an386] [--json]
    python3 bench/bench_update.py --transfer [--links pty,tcp,slcan,qemu] [--kinds mlp,nns] [--json]

``--transfer``: two random models of one shape per kind (``codegen.synthetic``: the configuration-D
MLP 250-100, a 72.6 KB image, and a 1024-prototype NNS, 199 KB), the first compiled into the
firmware as its factory model (so that the second fits the workspace), the second sent as a signed
image with ``host/update.py`` (BEGIN, DATA in 496-byte chunks stop-and-wait, COMMIT; then INFO and
CONFIRM) over the host device's pty, its TCP port, SLCAN + ISO-TP on its pty, and qemu mps2-an386's
UART on TCP. Reports seconds from BEGIN to COMMIT's reply, bytes per second, and the confirm.

Signs a real model image header (codegen/image.py, a fresh key), builds firmware/app/sigbench for
the board, runs it (qemu -icount for boards: SysTick ticks become instructions through the
calibration loop, as in codegen/budget.py) and reports instructions per verification (a good and a
corrupted signature) plus the flash (.text + .rodata) and RAM (.data + .bss) of the verifier's
objects from the link map. Exit 1 when the good signature fails or the bad one passes.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sparsepose.codegen import build, golden, image
from sparsepose.core.errors import SparseposeError

REPO = Path(__file__).resolve().parents[1]
SIG_OBJECTS = ("fe25519", "ge25519", "sc25519", "sha512-blocks", "sha512-hash", "ed25519", "verify", "sp_sig")


def write_vector(folder: Path) -> None:
    """``sp_sig_vector.h``: the signed bytes, signature and public key of a toy model's image."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ed25519

    sys.path.insert(0, str(REPO / "tests"))
    from link_fixtures import tiny_model

    from sparsepose.core.modelfile import load_model

    key = ed25519.Ed25519PrivateKey.generate()
    im = golden.integer_model(load_model(tiny_model(folder)))
    data = image.build_image(im, private_key=key)
    h = image.parse_header(data)
    pk = key.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)

    def arr(name: str, b: bytes) -> str:
        return f"static const uint8_t {name}[{len(b)}] = {{{', '.join(str(x) for x in b)}}};\n"

    (folder / "sp_sig_vector.h").write_text(
        "#include <stdint.h>\n"
        + arr("sp_sig_msg", data[: image.SIGNED_LEN])
        + arr("sp_sig_sig", h.signature)
        + arr("sp_sig_pk", pk)
    )


def object_sizes(build_dir: Path, target: str) -> dict[str, int]:
    """Flash and RAM bytes of the verifier's objects: on a board, what the link kept of them (the
    map's input sections after --gc-sections); on host, ``size -A`` of the objects."""
    board = build.board_info(target)
    flash = ram = 0
    if board.kind == "host":
        for obj in sorted((build_dir / "obj").rglob("*.o")):
            if obj.stem not in SIG_OBJECTS:
                continue
            out = subprocess.run(["size", "-A", str(obj)], capture_output=True, text=True, check=True).stdout
            for line in out.splitlines():
                parts = line.split()
                if len(parts) >= 2 and parts[1].isdigit():
                    if parts[0].startswith((".text", ".rodata")):
                        flash += int(parts[1])
                    elif parts[0].startswith((".data", ".bss")):
                        ram += int(parts[1])
        return {"flash_bytes": flash, "ram_bytes": ram}
    text = (build_dir / "sigbench.map").read_text()
    text = text[text.index("Linker script and memory map") :]
    section = ""
    for line in text.splitlines():
        parts = line.split()
        if line.startswith("."):  # an output section: its input sections follow, indented
            continue
        if parts and parts[0].startswith("."):
            section = parts[0]
            parts = parts[1:]
        if len(parts) == 3 and parts[0].startswith("0x") and parts[1].startswith("0x") and parts[2].endswith(".o"):
            if Path(parts[2]).stem in SIG_OBJECTS:
                size = int(parts[1], 16)
                if section.startswith((".text", ".rodata")):
                    flash += size
                elif section.startswith((".data", ".bss")):
                    ram += size
    return {"flash_bytes": flash, "ram_bytes": ram}


def measure(target: str, folder: Path) -> dict:
    ref = subprocess.run(["sh", str(REPO / "firmware/third_party/fetch.sh")], capture_output=True, text=True)
    if ref.returncode != 0:
        raise SparseposeError(f"fetching the Ed25519 sources failed:\n{ref.stderr}")
    write_vector(folder)
    out_dir = folder / f"sigbench-{target}"
    binary = build.make(target, "sigbench", out_dir, options={"SIG_VECTOR_DIR": str(folder)})
    rc, text = build.run(target, binary)
    kv: dict[str, dict[str, str]] = {}
    for line in text.splitlines():
        if line.startswith(("calib", "sig")):
            kv[line.split()[0]] = build.parse_kv(line)
    sig = kv["sig"]
    res: dict = {"target": target, "rc": rc, "good": int(sig["good"]), "bad": int(sig["bad"])}
    if build.board_info(target).kind == "host":
        res["good_us"], res["bad_us"] = int(sig["good_ticks"]), int(sig["bad_ticks"])
    else:
        calib = kv["calib"]
        ipt = int(calib["loop_instructions"]) / (int(calib["ticks"]) - int(calib["empty_ticks"]))
        res["good_instructions"] = round(int(sig["good_ticks"]) * ipt)
        res["bad_instructions"] = round(int(sig["bad_ticks"]) * ipt)
    res.update(object_sizes(out_dir, target))
    res["stack_note"] = "static buffers: 2 x (152 + 64) bytes in sp_sig.c, counted in ram_bytes"
    return res


TRANSFER_LINKS = ("pty", "tcp", "slcan", "qemu")
QEMU_BOARD = "mps2-an386"


def transfer_models(folder: Path, kind: str) -> tuple[Path, Path]:
    """The factory model and the update of ``kind`` (same shape, other seed) as .spz files."""
    from sparsepose.codegen import synthetic
    from sparsepose.core.modelfile import save_model

    extra = {"n_prototypes": 1024} if kind == "nns" else {}
    out = []
    for seed in (1, 2):
        path = folder / f"{kind}-{seed}.spz"
        save_model(synthetic.random_pose_model(kind, "D", seed=seed, **extra), path)
        out.append(path)
    return out[0], out[1]


def _transfer_one(link: str, binary: Path, image_bytes: bytes, timeout: float) -> dict:
    from sparsepose.host import emulator
    from sparsepose.host import update as U
    from sparsepose.host.client import DeviceClient
    from sparsepose.host.transports import open_transport

    if link == "qemu":
        dev = emulator.start_device(binary, QEMU_BOARD, "serial")
    else:
        dev = emulator.start_device(binary, "host", "can" if link == "slcan" else "serial", tcp=link == "tcp")
    try:
        client = DeviceClient(open_transport(dev.url), timeout=timeout)
        try:
            t0 = time.perf_counter()
            res = U.update(client, image_bytes)
            total = time.perf_counter() - t0
        finally:
            client.close()
    finally:
        dev.stop()
    return {
        "link": link,
        "image_bytes": res.image_bytes,
        "chunks": res.chunks,
        "repeats": res.repeats,
        "seconds": round(res.seconds, 3),
        "bytes_per_s": round(res.bytes_per_s),
        "begin_s": round(res.timings["begin"], 3),
        "data_s": round(res.timings["data"], 3),
        "commit_s": round(res.timings["commit"], 3),
        "confirm_s": round(res.timings.get("confirm", 0.0), 3),
        "total_s": round(total, 3),
    }


def measure_transfer(folder: Path, kinds: list[str], links: list[str], timeout: float = 3.0) -> list[dict]:
    """One update per (kind, link); see the module docstring."""
    from sparsepose.codegen import golden
    from sparsepose.codegen.image import build_image
    from sparsepose.core.keys import generate, load_private
    from sparsepose.core.modelfile import load_model
    from sparsepose.host import emulator

    key, pub = generate(folder / "bench-key")
    private = load_private(key)
    rows = []
    for kind in kinds:
        factory, update = transfer_models(folder, kind)
        image_bytes = build_image(golden.integer_model(load_model(update)), private_key=private)
        builds = {}
        for link in links:
            target = QEMU_BOARD if link == "qemu" else "host"
            if target not in builds:
                builds[target] = emulator.build_device(factory, target, folder / "build", pubkey=pub)
            row = {"kind": kind, "target": target, **_transfer_one(link, builds[target], image_bytes, timeout)}
            print(" ".join(f"{k}={v}" for k, v in row.items()), file=sys.stderr, flush=True)
            rows.append(row)
    return rows


def transfer_table(rows: list[dict]) -> str:
    """The Markdown table of docs/hub.md."""
    lines = [
        "| model | image | link | BEGIN | DATA | COMMIT | BEGIN..COMMIT | throughput | CONFIRM |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['kind'].upper()} | {r['image_bytes'] / 1000:.1f} kB | {r['link']} ({r['target']}) | "
            f"{r['begin_s']:.3f} s | {r['data_s']:.2f} s | {r['commit_s']:.3f} s | {r['seconds']:.2f} s | "
            f"{r['bytes_per_s'] / 1000:.1f} kB/s | {r['confirm_s']:.3f} s |"
        )
    return "\n".join(lines)


def _csv(text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    items = [t for t in text.split(",") if t]
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        raise SparseposeError(f"--{what} {text!r}: choose from {', '.join(allowed)}")
    return items


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", default="mps2-an386")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--transfer", action="store_true", help="measure whole updates over the links instead")
    ap.add_argument("--links", default=",".join(TRANSFER_LINKS), help="--transfer: pty,tcp,slcan,qemu")
    ap.add_argument("--kinds", default="mlp,nns", help="--transfer: mlp,nns")
    args = ap.parse_args(argv)
    if args.transfer:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                rows = measure_transfer(
                    Path(tmp), _csv(args.kinds, ("mlp", "nns"), "kinds"), _csv(args.links, TRANSFER_LINKS, "links")
                )
            except SparseposeError as exc:
                print(f"error: {exc}", file=sys.stderr)
                return 2
        load = " ".join(f"{x:.1f}" for x in os.getloadavg())
        print(json.dumps({"rows": rows, "load_average": load}, indent=2) if args.json else transfer_table(rows))
        print(f"load average at the end: {load} ({os.cpu_count()} cores)", file=sys.stderr)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        try:
            res = measure(args.target, Path(tmp))
        except SparseposeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    print(json.dumps(res, indent=2) if args.json else " ".join(f"{k}={v}" for k, v in res.items()))
    return 0 if res["good"] == 0 and res["bad"] != 0 and res["rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
