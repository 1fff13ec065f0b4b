# libFuzzer harness of the device side with a real model (fuzz_device.c). Not a firmware app: built
# by bench/fuzz_protocol.sh with
#   make -C firmware TARGET=host HOST_CC=clang SANITIZE=1 OPT=-O1 APP=fuzz_device \
#        APP_DIR=$PWD/firmware/fuzz/device MODEL_DIR=<codegen out> BUILD=<dir>
APP_SRCS := fuzz_device.c
APP_PORT_SRCS := src/crc16.c src/cobs.c src/protocol.c src/protocol_device.c src/isotp.c src/slcan.c
APP_CFLAGS := -fsanitize=fuzzer-no-link
APP_LDLIBS := -fsanitize=fuzzer
APP_NEEDS_MODEL := 1
