# The firmware library, part by part: the ONE list of its C sources (paths relative to firmware/).
# Every app, test, fuzzer and shared library names the parts it links in its app.mk
#   APP_PARTS := KERNEL MODEL PROTOCOL DEVICE LINK
# and the Makefile links $(SP_<part>_SRCS) for each. A new library file is added here and nowhere else.
#
#   KERNEL    fixed-point kernels (Q formats, dense layers, NNS distances, arccos) and the printer
#   MODEL     sp_infer, the generated model description (needs MODEL_DIR: `sparsepose codegen`), the
#             model loader (sp_image.c: a model run from a model image, the factory model otherwise),
#             the per-stream history of the motion features (sp_history.c) and the combination rule of
#             mlp+nns models (sp_combine.c), and the stream output smoother (sp_smooth.c)
#   PROTOCOL  the wire codecs: CRC-16, COBS, frames, ISO-TP, SLCAN (docs/protocol.md)
#   DEVICE    the device-side dispatcher on top of PROTOCOL and MODEL
#   LINK      the board's device link: BOARD_LINK_SRCS of ports/<board>/board.mk
#   UPDATE    the model update engine (A/B slots, boot state, MODEL_* messages; docs/protocol.md 3.12)
#             and its Ed25519 verifier, SUPERCOP's ref sources fetched into ED25519_REF by
#             third_party/fetch.sh (update.mk). Without it, DEVICE's sp_update_none.c answers NO_STORE.
SP_KERNEL_SRCS := src/sp_fixed.c src/sp_mlp.c src/sp_nns.c src/sp_print.c
SP_MODEL_SRCS := src/sp_infer.c src/sp_model.c src/sp_image.c src/sp_history.c src/sp_combine.c src/sp_smooth.c
SP_PROTOCOL_SRCS := src/crc16.c src/cobs.c src/protocol.c src/isotp.c src/slcan.c
SP_DEVICE_SRCS := src/protocol_device.c src/sp_flash_none.c src/sp_calib_device.c src/sp_calib_msg.c src/sp_calstore.c \
	src/sp_update_none.c
SP_LINK_SRCS = $(BOARD_LINK_SRCS)
ED25519_REF ?= build/third_party/ed25519-1.5/src/ed25519-supercop-ref
SP_ED25519_SRCS := $(addprefix $(ED25519_REF)/,fe25519.c ge25519.c sc25519.c sha512-blocks.c sha512-hash.c \
	ed25519.c verify.c)
SP_SIG_SRCS := src/sp_sig.c $(SP_ED25519_SRCS) # the verifier alone (also app/sigbench)
SP_UPDATE_SRCS := src/sp_update.c $(SP_SIG_SRCS)

# Hand-written inner loops per instruction set (BOARD_ISA of board.mk), linked with KERNEL unless
# PORTABLE=1 or NO_ASM=1.
SP_KERNEL_ASM_armv7em := src/sp_mac4_armv7em.S src/sp_nns_armv7em.S
SP_KERNEL_ASM_armv8m.main := $(SP_KERNEL_ASM_armv7em) # the same DSP instructions (Cortex-M33 with DSP)
SP_KERNEL_ASM_armv6m := src/sp_mac_armv6m.S src/sp_nns_armv6m.S # Cortex-M0/M0+: MULS loops, no DSP extension

SP_PARTS := KERNEL MODEL PROTOCOL DEVICE LINK UPDATE
