# C unit tests of the kernels (no model needed): make -C firmware TARGET=<board> APP=tests
APP_SRCS := test_kernels.c
APP_PARTS := KERNEL
