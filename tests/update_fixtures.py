"""What the model-update tests share: a second tiny model, valid inputs, and the "answers as" check.

The device tests (host port, qemu mps2-an386, STM32F405) update a device built for the tiny MLP of
``link_fixtures`` to the same MLP trained with another seed — same shape, other weights and hash —
and then check that the device really runs the model it reports.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparsepose.codegen import golden
from sparsepose.codegen import golden_calib as gc
from sparsepose.host.client import DeviceClient


def other_mlp(folder: Path) -> Path:
    """The tiny MLP of link_fixtures trained with seed 2, cached in the shared test folder."""
    import link_fixtures as testing

    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.dataset import load
    from sparsepose.core.modelfile import save_model
    from sparsepose.trainer.models import train

    path = folder / "tiny-mlp-D-seed2.spz"
    if not path.exists():
        opts = train.TrainOptions(
            kind="mlp", hidden=(16, 8), max_epochs=3, qat_epochs=1, seed=2, exclude_subjects=testing.HELD_OUT
        )
        save_model(train.train(load(testing.tiny_dataset(folder)), sensor_configuration("D"), opts), path)
    return path


def valid_inputs(im: golden.IntegerModel, seed: int = 7, n: int = 3) -> np.ndarray:
    """``n`` valid sensor inputs (Q14) drawn at random: none of them an image's own self-test vectors."""
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < n:
        s = golden.sensors_from_world(im, rng.normal(size=(1, len(im.sensor_segments), 4)))
        if int(golden.validate(s.astype(np.int64))[0]) == golden.SP_OK:
            out.append(s[0])
    return np.stack(out).astype(np.int16)


def answers_as(client: DeviceClient, im: golden.IntegerModel, mounts: np.ndarray | None = None, seed: int = 7) -> None:
    """HELLO names ``im`` and INFER is bit-exact with its golden model (on raw readings: with ``mounts``)."""
    assert client.hello().model_hash == im.content_hash
    x = valid_inputs(im, seed)
    want = golden.infer(im, x.astype(np.int64)) if mounts is None else gc.infer_raw(im, mounts, x)
    for i in range(len(x)):
        np.testing.assert_array_equal(client.infer(x[i]).pose, want[i])
