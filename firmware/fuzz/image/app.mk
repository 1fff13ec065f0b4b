# libFuzzer harness of the model loader (fuzz_image.c): sp_image_check_header, sp_image_load and,
# for an image that loads, sp_image_selftest, with a real model compiled in (its workspace bounds
# what loads). Built by tests/test_update_loader.py with
#   make -C firmware TARGET=host HOST_CC=clang SANITIZE=1 OPT=-O1 APP=fuzz/image MODEL_DIR=<codegen out>
APP_SRCS := fuzz_image.c
APP_PARTS := KERNEL MODEL
APP_CFLAGS := -fsanitize=fuzzer-no-link
APP_LDLIBS := -fsanitize=fuzzer
