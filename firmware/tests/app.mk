# C unit tests of the kernels (no model needed): make -C firmware TARGET=host|mps2-an386 APP=tests
APP_SRCS := test_kernels.c
APP_NEEDS_MODEL := 0
