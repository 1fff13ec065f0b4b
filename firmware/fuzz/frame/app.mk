# libFuzzer harness of the input side alone (frame receiver/parser, SLCAN, ISO-TP): built by
# bench/fuzz_protocol.sh with  make -C firmware TARGET=host HOST_CC=clang SANITIZE=1 OPT=-O1 APP=fuzz/frame
APP_SRCS := fuzz_frame.c
APP_PARTS := PROTOCOL
APP_CFLAGS := -fsanitize=fuzzer-no-link
APP_LDLIBS := -fsanitize=fuzzer
