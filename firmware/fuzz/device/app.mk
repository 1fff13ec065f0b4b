# libFuzzer harness of the device side with a real model (fuzz_device.c, its host peer host_peer.c)
# and the model update engine on a RAM flash store (fuzz_flash.c). Built by bench/fuzz_protocol.sh with
#   make -C firmware TARGET=host HOST_CC=clang SANITIZE=1 OPT=-O1 APP=fuzz/device MODEL_DIR=<codegen out> \
#        [PUBKEY=KEY.pub]
# (PUBKEY: the key the update seeds are signed with, firmware/update.mk).
APP_SRCS := fuzz_device.c host_peer.c fuzz_flash.c
# fuzz_flash.c is the host port's RAM store (ports/host/flash_file.c without --flash) that the harness
# erases before every input and that traps on a broken NOR rule: it replaces the port's
BOARD_SRCS := $(filter-out ports/host/flash_file.c,$(BOARD_SRCS))
APP_PARTS := KERNEL MODEL PROTOCOL DEVICE UPDATE
APP_CFLAGS := -fsanitize=fuzzer-no-link
APP_LDLIBS := -fsanitize=fuzzer
include $(FW)/update.mk
