# Ed25519 verification cost (bench/bench_update.py): verifies a real image header signature and
# a corrupted one, timing each with the SysTick calibration of the measuring apps. Needs the ref
# sources (sh firmware/third_party/fetch.sh) and SIG_VECTOR_DIR with sp_sig_vector.h. The verifier's
# files are sources.mk's SP_SIG_SRCS (the ones UPDATE links), ED25519_REF its fetched folder.
APP_SRCS := main.c $(addprefix ../../,$(SP_SIG_SRCS))
APP_PARTS := KERNEL
# the vendored sources compare int with unsigned long long (sign-compare): their only warning
APP_CFLAGS := -I$(FW)/$(ED25519_REF) -I$(abspath $(SIG_VECTOR_DIR)) -I$(FW)/app/common -Wno-sign-compare
