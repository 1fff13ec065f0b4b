# Ed25519 verification cost (bench/bench_update.py): verifies a real image header signature and
# a corrupted one, timing each with the SysTick calibration of the measuring apps. Needs the ref
# sources (sh firmware/third_party/fetch.sh) and SIG_VECTOR_DIR with sp_sig_vector.h.
ED25519_REF ?= build/third_party/ed25519-1.5/src/ed25519-supercop-ref
ED25519_REF_SRCS := fe25519.c ge25519.c sc25519.c sha512-blocks.c sha512-hash.c ed25519.c verify.c
APP_SRCS := main.c ../../src/sp_sig.c $(addprefix ../../$(ED25519_REF)/,$(ED25519_REF_SRCS))
APP_PARTS := KERNEL
# the vendored sources compare int with unsigned long long (sign-compare): their only warning
APP_CFLAGS := -I$(FW)/$(ED25519_REF) -I$(abspath $(SIG_VECTOR_DIR)) -I$(FW)/app/common -Wno-sign-compare
