# libFuzzer harness of the device side with a real model (fuzz_device.c, its host peer host_peer.c).
# Built by bench/fuzz_protocol.sh with
#   make -C firmware TARGET=host HOST_CC=clang SANITIZE=1 OPT=-O1 APP=fuzz/device MODEL_DIR=<codegen out>
APP_SRCS := fuzz_device.c host_peer.c
APP_PARTS := KERNEL MODEL PROTOCOL DEVICE
APP_CFLAGS := -fsanitize=fuzzer-no-link
APP_LDLIBS := -fsanitize=fuzzer
