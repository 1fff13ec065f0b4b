"""The update engine on the STM32F405 board (qemu netduinoplus2), issue 10.

The board's store is ``ports/cortex-m/flash_ram.c`` in the top 32 KB of its SRAM, at 0x20018000 (a
qemu stand-in for the chip's sector flash, docs/hub.md): 2 KB pages, slots of 10 KB. The device is the
tiny MLP of link_fixtures built with a public key (``PUBKEY=``); the update is the same MLP trained
with another seed, as ``codegen/image.py`` signs it for this board, sent by ``host/update.py``.
"""

from __future__ import annotations

import shutil

import pytest
from update_fixtures import answers_as, other_mlp

from sparsepose.codegen import golden
from sparsepose.codegen import image as I
from sparsepose.core.keys import generate, load_private
from sparsepose.core.modelfile import load_model
from sparsepose.host import emulator
from sparsepose.host import protocol as P
from sparsepose.host import update as U
from sparsepose.host.client import DeviceClient
from sparsepose.host.transports import open_transport

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which("qemu-system-arm") is None, reason="needs qemu-system-arm"),
    pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="needs arm-none-eabi-gcc"),
]

BOARD = "stm32f405"
SLOT_SIZE = 10 * 1024  # ports/stm32f405/board.mk: SP_FLASH_RAM_SLOT_SIZE


def test_signed_update_on_the_stm32f405_under_qemu(tmp_path_factory: pytest.TempPathFactory) -> None:
    import link_fixtures as testing

    folder = testing.shared_folder(tmp_path_factory)
    key_file, pub = generate(tmp_path_factory.mktemp("stm32-keys") / "owner")
    key = load_private(key_file)
    factory_path = testing.tiny_model(folder)
    factory = golden.integer_model(load_model(factory_path))
    other = golden.integer_model(load_model(other_mlp(folder)))
    img = I.build_image(other, core="cortex-m4", board=BOARD, private_key=key)
    assert len(img) <= SLOT_SIZE, f"the {len(img)}-byte image does not fit a {SLOT_SIZE}-byte slot"
    bad = bytearray(img)
    bad[I.HEADER_SIZE + 1000] ^= 1 << 5  # a payload bit: the SHA-512 in the signed header no longer matches

    binary = emulator.build_device(factory_path, BOARD, folder / "update-build", pubkey=pub)
    with emulator.start_device(binary, BOARD) as dev:
        c = DeviceClient(open_transport(dev.url), timeout=5.0)
        try:
            assert c.hello().model_update
            t = U.slots(c)
            assert (t.active, t.state, t.flags) == (0, 0, P.SLOTS_FLAG_STORE | P.SLOTS_FLAG_KEY)
            assert t.entries[0].model_hash == factory.content_hash and not t.entries[1].valid
            # the refused image: the factory model still answers, and no slot holds it
            with pytest.raises(U.UpdateRefused) as exc:  # sent as it is: U.update would check it first
                U.begin(c, bytes(bad[: I.HEADER_SIZE]))
                for off in range(I.HEADER_SIZE, len(bad), P.MAX_CHUNK):
                    U.send_data(c, off - I.HEADER_SIZE, bytes(bad[off : off + P.MAX_CHUNK]))
                U.commit(c)
            got = (exc.value.step, exc.value.error.code, exc.value.error.detail)
            assert got == ("MODEL_COMMIT", P.ErrorCode.IMAGE_HASH, 0), got
            t = U.slots(c)
            assert (t.active, t.state) == (0, 0) and not t.flags & P.SLOTS_FLAG_UPLOAD and not t.entries[1].valid
            answers_as(c, factory)
            # the signed update: on trial in slot A, bit-exact with its golden model, then confirmed
            r = U.update(c, img, confirm=False)
            t = r.table
            assert r.slot == "A" and t.on_trial and (t.active, t.state, t.fallback) == (1, 1, 0)
            assert t.entries[1].valid and t.entries[1].model_hash == other.content_hash
            assert t.entries[1].payload_length == len(img) - I.HEADER_SIZE
            answers_as(c, other)
            t = U.confirm(c, other.content_hash)
            assert (t.active, t.state, t.fallback, t.confirm_ms_left) == (1, 0, 1, 0)
            answers_as(c, other)
        finally:
            c.close()
