# Side-by-side benchmark: emlearn's generated float MLP (bench/bench_firmware.py writes
# $(EMLEARN_DIR)/emlearn_model.h) on the same board and measurement as app/cycles.
# Third-party code: compiled with the board's FPU if it has one (softfp ABI, links with the
# soft-float library) and without -Werror.
APP_SRCS := main.c
APP_PARTS := KERNEL
APP_CFLAGS := -I$(EMLEARN_DIR) -I$(EMLEARN_INCLUDE) -Wno-error -Wno-double-promotion -Wno-shadow -Wno-undef \
	$(if $(BOARD_FPU),-mfpu=$(BOARD_FPU) -mfloat-abi=softfp)
APP_LDLIBS := -lm
