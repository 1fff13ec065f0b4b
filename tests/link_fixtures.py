"""Small real models, datasets and built devices for the link tests and benches.

Nothing here is faked: the data come from the toy movement generator, the models from the trainer,
the devices from codegen + the firmware Makefile. Only the sizes are small. Each helper caches its
result by file name in the folder it is given, so the test modules of one pytest session share one
model and one firmware build when they pass the same folder (``shared_folder``).
"""

from __future__ import annotations

from pathlib import Path

#: subjects, frames per subject and seed of the tiny toy dataset; subject "toy2" is held out of training
TOY_SUBJECTS, TOY_FRAMES, TOY_SEED = 3, 160, 3
HELD_OUT = ("toy2",)


def shared_folder(tmp_path_factory: object) -> Path:
    """One folder per pytest session (``tmp_path_factory`` is pytest's session fixture)."""
    base = Path(tmp_path_factory.getbasetemp())  # type: ignore[attr-defined]
    folder = base / "sparsepose-link-shared"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def tiny_dataset(folder: str | Path) -> Path:
    """The toy dataset (3 subjects x 160 frames, 24 Hz) as ``folder/toy.spd``."""
    from sparsepose.core import toy
    from sparsepose.core.dataset import save

    path = Path(folder) / "toy.spd"
    if not path.exists():
        save(toy.generate(subjects=TOY_SUBJECTS, frames_per_subject=TOY_FRAMES, seed=TOY_SEED), path)
    return path


#: α of the tiny combination models: not ½, so that a device ignoring the image's α fails
TINY_ALPHA = 0.4


def tiny_model(folder: str | Path, kind: str = "mlp", config: str = "D", nns_tilt_copies: int = 0) -> Path:
    """A small model trained on :func:`tiny_dataset` without the ``HELD_OUT`` subject.

    ``mlp``: hidden layers 16-8, 3 epochs + 1 QAT epoch; ``nns`` and ``nns-motion`` (the NNS with
    motion features, Δ = 0.1 s): 64 k-means prototypes, k = 8; ``mlp+nns``: both of those members
    (MLP 16-8, 64 prototypes, k = 8), α = ``TINY_ALPHA``; ``mlp+nns-motion``: the same with the NNS
    member's motion features (Δ = 0.1 s). ``nns_tilt_copies``: pelvis-tilted copies in the NNS's
    database (``--nns-tilt-copies``; the nns kinds and the combinations).
    Saved as ``folder/tiny-<kind>-<config>.spz`` (``-tiltN`` before ``.spz`` with copies).
    """
    import dataclasses

    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.dataset import load
    from sparsepose.core.modelfile import save_model
    from sparsepose.trainer.models import train

    path = Path(folder) / f"tiny-{kind}-{config}{f'-tilt{nns_tilt_copies}' if nns_tilt_copies else ''}.spz"
    if path.exists():
        return path
    ds = load(tiny_dataset(folder))
    if kind == "mlp":
        opts = train.TrainOptions(
            kind="mlp", hidden=(16, 8), max_epochs=3, qat_epochs=1, seed=1, exclude_subjects=HELD_OUT
        )
    elif kind in ("nns", "nns-motion"):
        opts = train.TrainOptions(kind=kind, prototypes=64, k=8, seed=1, exclude_subjects=HELD_OUT)
    elif kind in ("mlp+nns", "mlp+nns-motion"):
        opts = train.TrainOptions(
            kind="mlp+nns",
            hidden=(16, 8),
            max_epochs=3,
            qat_epochs=1,
            prototypes=64,
            k=8,
            seed=1,
            alpha=TINY_ALPHA,
            motion_delta_s=0.1 if kind == "mlp+nns-motion" else None,
            exclude_subjects=HELD_OUT,
        )
    else:
        raise ValueError(f"kind must be mlp, nns, nns-motion, mlp+nns or mlp+nns-motion, not {kind!r}")
    if nns_tilt_copies:
        opts = dataclasses.replace(opts, nns_tilt_copies=nns_tilt_copies)
    return save_model(train.train(ds, sensor_configuration(config), opts), path)


def built_device(model: str | Path, target: str, folder: str | Path) -> Path:
    """The device app for ``model`` built for ``target`` under ``folder/build`` (make is incremental)."""
    from sparsepose.host import emulator

    return emulator.build_device(model, target, Path(folder) / "build")


def inproc_library(model: str | Path, folder: str | Path) -> Path:
    """The in-process device (firmware/app/inproc, a shared library) for ``model`` under ``folder/build``."""
    from sparsepose.host.transports.inproc import library_for

    return library_for(model, Path(folder) / "build")


def c_driver(folder: Path, source: str, units: tuple[str, ...]) -> Path:
    """A C test driver (``source``) linked with firmware/src ``units`` and a generated sp_scheme.h,
    built in ``folder`` with -Wall -Wextra -Werror -pedantic, under ASan/UBSan where the compiler has
    them; skips when there is no C compiler."""
    import shutil
    import subprocess

    import pytest

    from sparsepose.codegen import scheme

    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler")
    src = Path(__file__).resolve().parents[1] / "firmware" / "src"
    scheme.write(folder / "sp_scheme.h")
    (folder / "driver.c").write_text(source)
    flags = ["-std=c99", "-O1", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{src}", f"-I{folder}"]
    srcs = [str(folder / "driver.c"), *(str(src / u) for u in units)]
    out = folder / "driver"
    san = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all"]
    if subprocess.run([cc, *flags, *san, *srcs, "-o", str(out)], capture_output=True).returncode != 0:
        subprocess.run([cc, *flags, *srcs, "-o", str(out)], check=True, capture_output=True, text=True)
    return out


def inproc_client(model: str | Path, folder: str | Path, timeout: float = 2.0, retries: int = 1):
    """A DeviceClient on a fresh in-process device running ``model`` (built under ``folder/build``)."""
    from sparsepose.host.client import DeviceClient
    from sparsepose.host.transports.inproc import InprocDevice, InprocTransport

    lib = inproc_library(model, folder)
    return DeviceClient(InprocTransport(InprocDevice(lib), url=f"inproc://{model}"), timeout=timeout, retries=retries)


def sample_device_info(**change: object):
    """A DeviceInfo of a plausible host device (an MLP of one or more sensors), with fields changed as
    given: for tests of INFO's layout and of what consumes a device's INFO without a device."""
    from sparsepose.host import protocol as P

    base: dict[str, object] = dict(
        protocol_version=1,
        max_payload=512,
        firmware_version="0.1.0",
        build_target="host",
        model_hash="ab" * 32,
        kind="mlp",
        q_frac_bits=14,
        pelvis_inclination=False,
        cycle_unit="us",
        cpu_hz=0,
        sensor_segments=("Pelvis",),
        config_name="A",
        halves={"upper": P.HalfShape(1, 2, 0, 0, ()), "lower": P.HalfShape(1, 2, 0, 0, ())},
        flags=0,
    )
    base.update(change)
    return P.DeviceInfo(**base)  # type: ignore[arg-type]
