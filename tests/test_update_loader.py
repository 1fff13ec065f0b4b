"""The model loader (firmware/src/sp_image.h): model images (codegen/image.py) run from the flash store.

Real models and real images throughout: the factory model is the tiny test model compiled into the
firmware app ``firmware/app/imagecheck``; two other models of the same kind, trained here, are
written as images into flash slots A and B of the store (a file on the host port, the PSRAM store
of ports/cortex-m/flash_ram.c under qemu, put there by qemu's generic loader). The app loads them,
runs their self-tests and a few hundred random valid inputs, compares each pose bit for bit with
the golden integer model's, prints the INFO signature it built, and switches between A, B and the
factory model. Malformed images (every section truncated, oversized, misaligned; lying counts;
random byte flips) go through the host build under ASan + UBSan (``imagecheck --files``).
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from link_fixtures import shared_folder, tiny_dataset, tiny_model

from sparsepose.codegen import build, golden, image
from sparsepose.codegen.codegen import layer_dims, workspace_sizes
from sparsepose.core.modelfile import load_model, save_model
from sparsepose.core.quantisation import MODEL_KIND_IDS

pytestmark = pytest.mark.slow  # trains models and builds firmware

SLOT, PAGE = 256 * 1024, 4096
HOST_STORE = 2 * SLOT + 4 * PAGE
FLASH_MARK = 0x53504631  # ports/cortex-m/flash_ram.c: "SPF1" in the first word of the region
PSRAM = 0x21000000
HEADER = image.HEADER_SIZE
# codegen/image.py section tags (the contract)
DATA_TAGS = {image.T_INPUT_REF, image.T_OUTPUT_REF, image.T_WEIGHT, image.T_BIAS, image.T_MULT, image.T_SHIFT}
DATA_TAGS |= {image.T_PROTO_IN, image.T_PROTO_OUT, image.T_ANGLE_TABLE, image.T_SELFTEST_IN, image.T_SELFTEST_OUT}
DATA_TAGS |= {image.T_MOTION}  # Δ: a value the stateless self-test cannot see (streams do: test_nns_motion_device)
DATA_TAGS |= {image.T_COMBINE}  # α: a small change may leave the 4 self-test poses as they are (test_combo_loader)
SECTIONS, TOO_BIG, SELFTEST, INCOMPLETE = 37, 30, 38, 33
# the two image models of each kind (both fit the tiny factory model's workspace)
VARIANTS = {
    "mlp": ({"hidden": (12, 8), "seed": 2}, {"hidden": (16, 16), "seed": 3}),
    "nns": ({"prototypes": 48, "k": 6, "seed": 2}, {"prototypes": 64, "k": 4, "seed": 3}),
    "nns-motion": ({"prototypes": 48, "k": 6, "seed": 2}, {"prototypes": 64, "k": 4, "seed": 3}),
    "mlp+nns": (  # tests/test_combo_loader.py
        {"hidden": (12, 8), "prototypes": 48, "k": 6, "seed": 2, "alpha": 0.3},
        {"hidden": (16, 16), "prototypes": 64, "k": 4, "seed": 3, "alpha": 0.7},
    ),
}
N_VECTORS = {"host": 300, "mps2-an386": 200}


def train_variant(folder: Path, kind: str, i: int) -> Path:
    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.dataset import load
    from sparsepose.trainer.models import train

    path = folder / f"loader-{kind}-{i}.spz"
    if path.exists():
        return path
    opts = dict(VARIANTS[kind][i])
    extra = {"max_epochs": 3, "qat_epochs": 1} if kind in ("mlp", "mlp+nns") else {}
    o = train.TrainOptions(kind=kind, exclude_subjects=("toy2",), **opts, **extra)  # type: ignore[arg-type]
    return save_model(train.train(load(tiny_dataset(folder)), sensor_configuration("D"), o), path)


class Case:
    """One kind: the factory model's codegen folder, the two image models, their images."""

    def __init__(self, folder: Path, kind: str) -> None:
        from sparsepose.host import emulator

        self.kind = kind
        self.folder = folder
        self.factory = tiny_model(folder, kind)
        self.model_dir = emulator.codegen_model(self.factory, folder / f"loader-gen-{kind}")
        self.factory_im = golden.integer_model(load_model(self.factory))
        self.models = [train_variant(folder, kind, i) for i in range(2)]
        self.ims = [golden.integer_model(load_model(m)) for m in self.models]
        self.images = [image.build_image(im) for im in self.ims]
        self._builds: dict[tuple[str, bool], Path] = {}

    def app(self, target: str, sanitize: bool = False) -> Path:
        key = (target, sanitize)
        if key not in self._builds:
            out = self.folder / f"imagecheck-{self.kind}-{target}{'-asan' if sanitize else ''}"
            opts = {"SANITIZE": "1"} if sanitize else None
            self._builds[key] = build.make(target, "imagecheck", out, model_dir=self.model_dir, options=opts)
        return self._builds[key]


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared_folder(tmp_path_factory)


@pytest.fixture(scope="module", params=["mlp", "nns", "nns-motion"])
def case(request: pytest.FixtureRequest, folder: Path) -> Case:
    return Case(folder, request.param)


# ---------------------------------------------------------------------------------------- helpers


def vectors(im: golden.IntegerModel, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random valid sensor inputs (int16 Q14) and the golden model's poses for them."""
    rng = np.random.default_rng(seed)
    out = np.zeros((0, len(im.sensor_segments), 4), dtype=np.int16)
    while len(out) < n:
        s = golden.sensors_from_world(im, rng.normal(size=(n, len(im.sensor_segments), 4)))
        out = np.concatenate([out, s[golden.validate(s.astype(np.int64)) == golden.SP_OK]])
    inputs = out[:n].astype(np.int16)
    return inputs, golden.infer(im, inputs.astype(np.int64)).astype(np.int16)


def slot_blob(img: bytes, inputs: np.ndarray, poses: np.ndarray) -> bytes:
    """The image, then (8-byte aligned) the app's test vectors: "SPTV", u32 count, inputs, poses."""
    pad = b"\0" * ((-len(img)) % 8)
    blob = img + pad + b"SPTV" + struct.pack("<I", len(inputs)) + inputs.astype("<i2").tobytes()
    blob += poses.astype("<i2").tobytes()
    assert len(blob) <= SLOT
    return blob


def store(slots: list[bytes]) -> bytes:
    """The host store (ports/host/flash_file.c): slot A at 0, slot B at 256 KB, erased elsewhere."""
    data = bytearray(b"\xff" * HOST_STORE)
    for i, blob in enumerate(slots):
        data[i * SLOT : i * SLOT + len(blob)] = blob
    return bytes(data)


def run_slots(app: Path, target: str, slots: list[bytes], tmp: Path) -> tuple[int, str]:
    if target == "host":
        (tmp / "store.bin").write_bytes(store(slots))
        res = subprocess.run([str(app), "--flash", str(tmp / "store.bin")], capture_output=True, text=True, timeout=120)
        return res.returncode, res.stdout + res.stderr
    # flash_ram.c: the format mark, then the store one page in
    region = struct.pack("<I", FLASH_MARK) + b"\0" * (PAGE - 4) + store(slots)[: 2 * SLOT]
    (tmp / "psram.bin").write_bytes(region)
    cmd = build.qemu_command(build.board_info(target), app)
    cmd += ["-device", f"loader,file={tmp / 'psram.bin'},addr={PSRAM:#x},force-raw=on"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    return res.returncode, res.stdout + res.stderr


def lines(out: str) -> dict[tuple[str, str], dict[str, str]]:
    """``slot A k=v ...`` -> {("slot", "A"): {k: v}}; ``switch k=v`` -> {("switch", ""): ...}."""
    got = {}
    for line in out.splitlines():
        parts = line.split()
        if parts and parts[0] in ("slot", "sig", "vectors", "switch"):
            name = parts[1] if len(parts) > 1 and "=" not in parts[1] else ""
            got[(parts[0], name)] = build.parse_kv(line)
    return got


def expected_sig(im: golden.IntegerModel) -> dict[str, str]:
    """The signature fields imagecheck prints, from the golden integer model."""

    def half(h: golden.IntegerHalf) -> str:
        protos = int(h.proto_in.shape[0]) if h.proto_in is not None else 0
        k = h.k if im.kind != "mlp" else 0
        return f"{h.n_features},{h.n_outputs},{k},{protos}," + ":".join(map(str, layer_dims(h)))

    return {
        "hash": im.content_hash,
        "kind": im.kind,
        "kind_id": str(MODEL_KIND_IDS[im.kind]),
        "n_sensors": str(len(im.sensor_segments)),
        "config": im.config,
        "pelvis": str(int(im.pelvis_inclination)),
        "macs": str(im.macs),
        "k_max": str(workspace_sizes(im)["k_max"] if im.kind != "mlp" else 0),
        "n_segments": "23",
        "q_frac_bits": "14",
        "segments": ",".join(map(str, im.sensor_segments)),
        "u": half(im.halves[0]),
        "l": half(im.halves[1]),
    }


def sections_at(img: bytes) -> list[tuple[int, int, int]]:
    """(offset in the image, tag, length) of every section."""
    out, pos = [], HEADER
    for _ in range(struct.unpack_from("<H", img, 48)[0]):
        tag, _half, length = struct.unpack_from("<HHI", img, pos)
        out.append((pos, tag, length))
        pos += 8 + length + (-length) % 8
    assert pos == len(img)
    return out


def with_payload_len(img: bytearray, delta: int) -> bytearray:
    struct.pack_into("<I", img, 44, struct.unpack_from("<I", img, 44)[0] + delta)
    return img


def check_files(case: Case, images: list[bytes], tmp: Path, *args: str) -> list[tuple[str, int, int]]:
    """(stage, rc, detail) of each image through `imagecheck --files` (ASan + UBSan build)."""
    tmp.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, data in enumerate(images):
        paths.append(tmp / f"img{i:05d}")
        paths[-1].write_bytes(data)
    res = subprocess.run(
        [str(case.app("host", sanitize=True)), *args, "--files", *map(str, paths)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0 and "runtime error" not in res.stderr and "Sanitizer" not in res.stderr, res.stderr
    got = []
    for line in res.stdout.splitlines():
        kv = build.parse_kv(line)
        got.append((kv["stage"], int(kv["rc"]), int(kv["detail"])))
    assert len(got) == len(images)
    return got


# ------------------------------------------------------------------------------------------ tests


@pytest.mark.parametrize(("target", "sanitize"), [("host", False), ("host", True), ("mps2-an386", False)])
def test_images_run_bit_exact_and_switch(case: Case, target: str, sanitize: bool, tmp_path: Path) -> None:
    if target != "host" and not build.have_arm_toolchain():
        pytest.skip("arm-none-eabi-gcc / qemu-system-arm not installed")
    n = N_VECTORS[target]
    slots = [
        slot_blob(img, *vectors(im, n, seed=10 + i))
        for i, (img, im) in enumerate(zip(case.images, case.ims, strict=True))
    ]
    rc, out = run_slots(case.app(target, sanitize), target, slots, tmp_path)
    got = lines(out)
    assert rc == 0, out
    assert got[("sig", "factory")]["hash"] == case.factory_im.content_hash
    for name, im in zip("AB", case.ims, strict=True):
        for stage in ("header", "load", "selftest"):
            assert got[("slot", name)][stage] == "0/0", (name, stage, out)
        assert got[("sig", name)] == expected_sig(im), out
        assert got[("vectors", name)] == {"count": str(n), "mismatches": "0"}, out
    assert len({im.content_hash for im in [case.factory_im, *case.ims]}) == 3  # three different models
    assert got[("switch", "")] == {"checks": "4", "failures": "0", "factory_hash": case.factory_im.content_hash}


def test_loaded_signature_equals_the_compiled_one(case: Case, tmp_path: Path) -> None:
    """The INFO signature built from an image is the one codegen compiles for the same model."""
    from sparsepose.host import emulator

    model_dir = emulator.codegen_model(case.models[0], tmp_path / "gen")
    app = build.make("host", "imagecheck", tmp_path / "build", model_dir=model_dir)
    (tmp_path / "store.bin").write_bytes(store([case.images[0]]))
    res = subprocess.run([str(app), "--flash", str(tmp_path / "store.bin")], capture_output=True, text=True, timeout=60)
    got = lines(res.stdout)
    assert res.returncode == 0, res.stdout + res.stderr
    assert got[("sig", "A")] == got[("sig", "factory")] == expected_sig(case.ims[0])


def test_selftest_failure_names_the_vector(case: Case, tmp_path: Path) -> None:
    img = case.images[0]
    st_out = next(s for s in sections_at(img) if s[1] == image.T_SELFTEST_OUT)
    st_in = next(s for s in sections_at(img) if s[1] == image.T_SELFTEST_IN)
    bad = []
    for v in range(image.SELFTEST_VECTORS):  # one component of one segment of vector v's expected pose
        b = bytearray(img)
        at = st_out[0] + 8 + (v * 23 + 7) * 8 + 2
        struct.pack_into("<h", b, at, struct.unpack_from("<h", b, at)[0] ^ 1)
        bad.append(bytes(b))
    b = bytearray(img)  # an invalid input (the NaN-like sentinel) in vector 2
    struct.pack_into("<h", b, st_in[0] + 8 + 2 * len(case.ims[0].sensor_segments) * 8, -32768)
    bad.append(bytes(b))
    got = check_files(case, [img, *bad], tmp_path)
    assert got[0] == ("ok", 0, 0)
    assert got[1:] == [("selftest", SELFTEST, v) for v in range(image.SELFTEST_VECTORS)] + [("selftest", SELFTEST, 2)]


def test_malformed_sections_are_refused_with_their_index(case: Case, tmp_path: Path) -> None:
    img = case.images[0]
    secs = sections_at(img)
    cases: list[tuple[str, bytes, int]] = []
    for i, (pos, tag, length) in enumerate(secs):
        for what, delta in (("truncated", -1), ("oversized", 8)):
            if length + delta < 0:
                continue
            b = bytearray(img)
            struct.pack_into("<I", b, pos + 4, length + delta)
            cases.append((f"{what} section {i} (tag {tag})", bytes(b), i))
        # misaligned: 4 bytes before the section, so its header is no longer 8-byte aligned
        b = with_payload_len(bytearray(img[:pos] + b"\0\0\0\0" + img[pos:]), 4)
        cases.append((f"misaligned section {i} (tag {tag})", bytes(b), i))
        b = bytearray(img)  # a tag this format does not have
        struct.pack_into("<H", b, pos, 99)
        cases.append((f"unknown tag at section {i}", bytes(b), i))
    n = len(secs)
    for delta, detail in ((1, n), (-1, n - 1)):  # the section count lies
        b = bytearray(img)
        struct.pack_into("<H", b, 48, n + delta)
        cases.append((f"n_sections {n + delta}", bytes(b), detail))
    got = check_files(case, [c[1] for c in cases], tmp_path)
    for (what, _, detail), result in zip(cases, got, strict=True):
        assert result == ("load", SECTIONS, detail), what
    # an image whose base is not 8-byte aligned
    assert check_files(case, [img], tmp_path / "shift", "--shift", "4") == [("load", SECTIONS, 0)]


def test_lying_counts_are_refused(case: Case, tmp_path: Path) -> None:
    img = case.images[0]
    secs = sections_at(img)
    cases = []
    half = next(pos for pos, tag, _ in secs if tag == image.T_HALF)
    fields = {"n_inputs": 0, "n_features": 1, "n_outputs": 3, "n_layers": 4}
    for name, off in fields.items():
        for delta in (1, -1):
            b = bytearray(img)
            b[half + 8 + off] = (b[half + 8 + off] + delta) % 256
            cases.append((f"{name} {delta:+d}", bytes(b)))
    for name, off in (("n_protos", 6), ("k", 8)):
        for delta in (1, -1):
            b = bytearray(img)
            struct.pack_into("<H", b, half + 8 + off, (struct.unpack_from("<H", b, half + 8 + off)[0] + delta) % 65536)
            cases.append((f"{name} {delta:+d}", bytes(b)))
    b = bytearray(img)
    b[HEADER + 8] += 1  # T_MODEL n_sensors
    cases.append(("n_sensors +1", bytes(b)))
    b = bytearray(img)
    struct.pack_into("<H", b, 50, image.SELFTEST_VECTORS + 1)  # header n_selftest
    cases.append(("n_selftest +1", bytes(b)))
    ws = next(pos for pos, tag, _ in secs if tag == image.T_WORKSPACE)
    for j in range(6):  # each workspace size one larger: no longer what the model needs
        b = bytearray(img)
        struct.pack_into("<I", b, ws + 8 + 4 * j, struct.unpack_from("<I", b, ws + 8 + 4 * j)[0] + 1)
        cases.append((f"workspace[{j}] +1", bytes(b)))
    got = check_files(case, [c[1] for c in cases], tmp_path)
    for (what, _), (stage, rc, detail) in zip(cases, got, strict=True):
        if what.startswith("k ") and stage == "selftest":  # a k the workspace holds: another model,
            assert rc == SELFTEST, what  # which the self-test tells from the image's
            continue
        assert stage == "load" and rc in (SECTIONS, TOO_BIG), (what, stage, rc, detail)
        if rc == TOO_BIG:
            assert detail == 2, what


def test_header_checks_in_spec_order(case: Case, tmp_path: Path) -> None:
    img = case.images[0]

    def patched(off: int, data: bytes) -> bytes:
        return img[:off] + data + img[off + len(data) :]

    cases = [
        (patched(0, b"SPMX"), ("header", 25, 1)),
        (patched(6, struct.pack("<H", 128)), ("header", 25, 2)),
        (patched(10, struct.pack("<H", 2)), ("header", 25, 3)),
        (patched(52, b"\1"), ("header", 25, 3)),
        (patched(255, b"\1"), ("header", 25, 3)),
        (patched(12, b"any\0x"), ("header", 25, 3)),  # junk after the name's NUL
        (patched(48, struct.pack("<H", 0)), ("header", 25, 4)),
        (patched(50, struct.pack("<H", 0)), ("header", 25, 4)),
        (patched(4, struct.pack("<H", 2)), ("header", 26, 1)),
        (patched(8, b"\3"), ("header", 27, 3)),  # a kind this firmware has no kernels for
        (patched(9, b"\2"), ("header", 28, 1)),
        (patched(12, b"cortex-m7\0"), ("header", 29, 1)),
        (patched(12, b"host\0"), ("ok", 0, 0)),  # this build's core
        (patched(28, b"stm32f405\0"), ("header", 29, 2)),
        (patched(28, b"host\0"), ("ok", 0, 0)),  # this build's board
        (img[:-8], ("load", INCOMPLETE, 8)),
        (img[:100], ("load", INCOMPLETE, HEADER - 100)),
    ]
    got = check_files(case, [c[0] for c in cases], tmp_path)
    assert got == [c[1] for c in cases]
    assert check_files(case, [img], tmp_path / "small", "--slot-size", str(len(img) - 1)) == [("header", TOO_BIG, 1)]
    assert check_files(case, [img], tmp_path / "fits", "--slot-size", str(len(img))) == [("ok", 0, 0)]


def test_the_other_kind_needs_its_workspace(case: Case, folder: Path, tmp_path: Path) -> None:
    other = tiny_model(folder, "nns" if case.kind == "mlp" else "mlp")
    other_img = image.build_image(golden.integer_model(load_model(other)))
    own_img = image.build_image(case.factory_im)
    got = check_files(case, [other_img, own_img], tmp_path)
    if case.kind == "mlp":  # an MLP firmware has no NNS workspace (SP_MAX_PROTOS = 1, no histogram)
        assert got == [("load", TOO_BIG, 2), ("ok", 0, 0)]
    else:  # both kernels are linked: the NNS firmware's buffers (48 activations) hold the tiny MLP
        assert got == [("ok", 0, 0), ("ok", 0, 0)]


def test_workspace_min_runs_the_other_kind(folder: Path, tmp_path: Path) -> None:
    """An MLP firmware built with WORKSPACE_MIN (sp_infer.h) for NNS sizes runs NNS images bit-exact."""
    mlp, nns = Case(folder, "mlp"), Case(folder, "nns")
    ws = {k: max(workspace_sizes(im)[k] for im in nns.ims) for k in ("k_max", "max_protos", "hist_len")}
    opts = {"SANITIZE": "1", "WORKSPACE_MIN": f"K_MAX={ws['k_max']} MAX_PROTOS={ws['max_protos']} HIST_LEN=512"}
    app = build.make("host", "imagecheck", tmp_path / "build", model_dir=mlp.model_dir, options=opts)
    slots = [
        slot_blob(img, *vectors(im, 100, seed=20 + i))
        for i, (img, im) in enumerate(zip(nns.images, nns.ims, strict=True))
    ]
    rc, out = run_slots(app, "host", slots, tmp_path)
    got = lines(out)
    assert rc == 0, out
    assert got[("sig", "factory")]["kind"] == "mlp"
    for name, im in zip("AB", nns.ims, strict=True):
        assert got[("slot", name)]["load"] == got[("slot", name)]["selftest"] == "0/0", out
        assert got[("sig", name)] == expected_sig(im)
        assert got[("vectors", name)] == {"count": "100", "mismatches": "0"}
    assert got[("switch", "")]["failures"] == "0"


def test_random_byte_flips_are_refused_or_caught(case: Case, tmp_path: Path) -> None:
    """1 000 flips per kind (2 000 in all), each one random byte of the payload changed: every flip is
    refused by the loader or caught by the self-test, except value changes in data arrays that the 4
    self-test poses do not see (the payload's SHA-512 at COMMIT catches those)."""
    img = case.images[0]
    secs = sections_at(img)
    rng = np.random.default_rng(7 if case.kind == "mlp" else 8)
    # 500 anywhere in the payload, 500 in its structure (section headers, counts, indices, padding)
    structure = [at for at in range(HEADER, len(img)) if not in_data(secs, at)]
    where = np.concatenate([rng.integers(HEADER, len(img), size=500), rng.choice(structure, size=500)])
    flips = []
    for at in where:
        b = bytearray(img)
        b[at] ^= int(rng.integers(1, 256))
        flips.append(bytes(b))
    got = check_files(case, flips, tmp_path)
    passed = 0
    for at, (stage, rc, _detail) in zip(where, got, strict=True):
        assert rc in (0, SECTIONS, TOO_BIG, SELFTEST), (at, stage, rc)
        if rc == 0:  # accepted: only a value in a data array, or an INFO-only field, can be without effect
            passed += 1  # on the 4 self-test poses (config name, pelvis flag and k bound of T_MODEL)
            assert in_data(secs, int(at)), int(at)
    structural = sum(1 for at in where if not in_data(secs, int(at)))
    assert structural >= 500  # and every one of them was refused or caught (the assert above)
    print(f"{case.kind}: {len(flips)} flips, {structural} outside data arrays, {passed} accepted")


def in_data(secs: list[tuple[int, int, int]], at: int) -> bool:
    """Whether image byte ``at`` is a value of a data array or an INFO-only field of T_MODEL."""
    for pos, tag, length in secs:
        first = pos + 8 + (1 if tag == image.T_MODEL else 0)
        if first <= at < pos + 8 + length:
            return tag in DATA_TAGS | {image.T_MODEL}
    return False


def test_fuzz_image_load_short_run(case: Case, tmp_path: Path) -> None:
    """libFuzzer on sp_image_load + self-test (firmware/fuzz/image), seeded with both images, 5 s."""
    if shutil.which("clang") is None:
        pytest.skip("clang not installed")
    fuzzer = build.make(
        "host",
        "fuzz/image",
        tmp_path / "build",
        model_dir=case.model_dir,
        options={"HOST_CC": "clang", "SANITIZE": "1", "OPT": "-O1"},
    )
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    for i, img in enumerate(case.images):
        (corpus / f"seed{i}").write_bytes(img)
    res = subprocess.run(
        [str(fuzzer), "-max_total_time=5", "-max_len=65536", "-timeout=5", "-print_final_stats=1", str(corpus)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert not list(tmp_path.glob("crash-*")) and not list(tmp_path.glob("timeout-*"))
    runs = [int(line.split()[1]) for line in res.stderr.splitlines() if line.startswith("Done ")]
    assert runs and runs[0] > 100, res.stderr[-2000:]
