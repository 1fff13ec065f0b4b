"""Power cuts at every flash operation of model updates and calibration stores (host/powercut.py).

The host-build device (the real firmware, its store in a file, ``--cut-after N``) is cut at each
flash operation in turn of: an update from the factory model into slot A and one from A into B
(BEGIN … COMMIT … CONFIRM), a confirm, a ROLLBACK, a confirm timeout, a boot with a trial in the
boot state, a FACTORY switch and a calibration store; after each cut it restarts on the same file
and must boot, answer HELLO, run the old or the new model bit-exactly (INFER against the golden
model), show a consistent slot table and the old or the new calibration. Both test-model kinds
(MLP, NNS). The full run (``-m slow``) cuts over 1 000 times; the quick subset samples a few dozen.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from sparsepose.codegen import golden, image, synthetic
from sparsepose.codegen import golden_calib as gc
from sparsepose.core import quaternion as qt
from sparsepose.core import sensors as S
from sparsepose.core.modelfile import load_model
from sparsepose.host import calibrate as C
from sparsepose.host import emulator
from sparsepose.host import powercut as PC

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc for the host device")

#: MODEL_DATA sizes of the two updates per kind: the device's max_chunk (as ``sparsepose flash``
#: sends), and a size that is not a multiple of the 8-byte write unit, so that the device's
#: partial-unit buffering is cut too (one flash write per chunk: many operations per image; the
#: NNS image is 3.4 times the MLP's, its chunk twice as large to keep the run within minutes)
CHUNKS = {"mlp": (None, 28), "nns": (None, 60)}
LIMIT = gc.motion_q14_of_deg(C.DEFAULT_STILL_DEG)


def _window(seed: int) -> np.ndarray:
    raw = C.raw_inputs(np.zeros((0, 5, 4)), np.tile(qt.IDENTITY, (24, 5, 1)), S.PAPER_MEASURED_NOISE, seed)
    return raw.window_q14


def _twin(model, kind: str, seed: int):
    """A random model of the factory model's shape (it fits the firmware's workspace)."""
    if kind == "mlp":
        hidden = tuple(layer.weight.shape[0] for layer in model.halves["upper"].layers[:-1])
        return synthetic.random_pose_model(
            "mlp", model.config.name, hidden=hidden, pelvis_inclination=model.pelvis_inclination, seed=seed
        )
    nns = model.halves["upper"]
    assert nns.prototype_inputs is not None
    return synthetic.random_pose_model(
        "nns",
        model.config.name,
        n_prototypes=int(nns.prototype_inputs.shape[0]),
        k=int(nns.k),
        pelvis_inclination=model.pelvis_inclination,
        seed=seed,
    )


class Bench:
    def __init__(self, folder: Path, kind: str) -> None:
        import link_fixtures as testing

        from sparsepose.core.keys import generate, load_private

        key = folder / "powercut-key"
        if not key.exists():
            generate(key)
        private = load_private(key)
        factory_path = testing.tiny_model(folder, kind=kind)
        factory = load_model(factory_path)
        self.binary = emulator.build_device(factory_path, "host", folder / "build", pubkey=f"{key}.pub")
        models = {factory.content_hash: golden.integer_model(factory)}
        uploads = []
        for seed in (11, 12):
            im = golden.integer_model(_twin(factory, kind, seed))
            models[im.content_hash] = im
            uploads.append(PC.Upload(im.content_hash, image.build_image(im, private_key=private)))
        from cryptography.hazmat.primitives.asymmetric import ed25519

        other = ed25519.Ed25519PrivateKey.generate()
        foreign = PC.Upload(uploads[1].model_hash, image.build_image(models[uploads[1].model_hash], private_key=other))
        inputs = image.selftest_inputs(models[factory.content_hash], 3)
        self.known = PC.Known(models, inputs)
        self.scenarios = PC.standard_scenarios(
            factory.content_hash, uploads[0], uploads[1], (_window(1), _window(2)), LIMIT, CHUNKS[kind], foreign=foreign
        )


_BENCHES: dict[str, Bench] = {}


def _bench(kind: str, tmp_path_factory: pytest.TempPathFactory) -> Bench:
    import link_fixtures as testing

    if kind not in _BENCHES:
        _BENCHES[kind] = Bench(testing.shared_folder(tmp_path_factory), kind)
    return _BENCHES[kind]


@pytest.fixture(scope="module", params=["mlp", "nns"])
def bench(request, tmp_path_factory: pytest.TempPathFactory) -> Bench:
    return _bench(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def mlp_bench(tmp_path_factory: pytest.TempPathFactory) -> Bench:
    return _bench("mlp", tmp_path_factory)


def _run(bench: Bench, tmp_path: Path, name: str, stride: int = 1) -> PC.Report:
    sc = next(s for s in bench.scenarios if s.name == name)
    dev = PC.HostDevice(bench.binary, tmp_path / "flash.bin")
    rep = PC.run_scenario(dev, bench.known, sc, stride=stride)
    print(rep.to_json())
    assert not rep.failures, "\n".join(rep.failures[:20])
    assert rep.finished_at > rep.first and rep.cuts >= 1
    return rep


SCENARIOS = [
    "refused image",
    "update factory->A",
    "update A->B",
    "confirm",
    "rollback",
    "confirm timeout",
    "boot with a trial",
    "factory",
    "calibration store",
]


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_every_flash_operation(bench: Bench, tmp_path: Path, name: str) -> None:
    rep = _run(bench, tmp_path, name)
    assert rep.cuts == rep.finished_at - rep.first  # every operation, none skipped


@pytest.mark.parametrize(("name", "stride"), [("update A->B", 8), ("factory", 1), ("calibration store", 1)])
def test_quick_sample(mlp_bench: Bench, tmp_path: Path, name: str, stride: int) -> None:
    """A few dozen cut points (every 8th operation of an update, every one of the short scenarios)."""
    _run(mlp_bench, tmp_path, name, stride=stride)
