#!/usr/bin/env bash
# Fuzz the firmware's protocol side with libFuzzer under ASan + UBSan for a bounded time.
#
#   bench/fuzz_protocol.sh [SECONDS=60] [WORKDIR] [MODEL_DIR] [DEVICE_SECONDS=SECONDS]
#
# 1. fuzz_frame: the input side alone (frame receiver/parser, SLCAN, ISO-TP), SECONDS.
# 2. with MODEL_DIR (a folder written by `sparsepose codegen MODEL --out DIR`): fuzz_device, the
#    whole device side with that real model linked in (dispatcher, sp_infer, serial and CAN links,
#    raw CAN streaming; invariants in firmware/fuzz/device/fuzz_device.c), DEVICE_SECONDS.
# Environment for fuzz_device: PUBKEY=KEY.pub builds that key in (firmware/update.mk: the update engine
# accepts images signed with it), DEVICE_SEEDS=DIR adds its files to the seed corpus (e.g. signed
# update sessions, tests/test_protocol_fuzz.py), DEVICE_MAX_LEN (default 4096) the longest input.
# Both are built through the firmware Makefile (APP=fuzz/frame, APP=fuzz/device; HOST_CC=clang
# SANITIZE=1), so they compile exactly the library parts (firmware/sources.mk) the device app does.
# Exit 0 when no crash was found; a crash leaves its input in WORKDIR (crash-*), non-zero exit.
set -euo pipefail
SECONDS_TO_RUN="${1:-60}"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
WORK="${2:-$(mktemp -d "${TMPDIR:-/tmp}/sparsepose-fuzz.XXXXXX")}"
MODEL_DIR="${3:-}"
DEVICE_SECONDS="${4:-$SECONDS_TO_RUN}"
CLANG="${CLANG:-clang}"
command -v "$CLANG" >/dev/null || { echo "fuzz_protocol: $CLANG not found" >&2; exit 3; }
WORK="$(mkdir -p "$WORK" && cd "$WORK" && pwd)"
FW="$ROOT/firmware"

run_fuzzer() { # name seconds corpus [max_len]
  (cd "$WORK" && "./$1" -max_total_time="$2" -max_len="${4:-4096}" -timeout=5 -print_final_stats=1 "$3" 2>&1 | tail -n 8)
  if compgen -G "$WORK/crash-*" >/dev/null || compgen -G "$WORK/timeout-*" >/dev/null; then
    echo "fuzz_protocol: $1 found a crash (inputs in $WORK)" >&2
    exit 1
  fi
}

# ---------------------------------------------------------------- build (both at once)
fw_make() { # app build-dir [make args...]
  local app="$1" build="$2"
  shift 2
  make -s -C "$FW" TARGET=host HOST_CC="$CLANG" SANITIZE=1 OPT=-O1 APP="$app" BUILD="$build" "$@"
}
if [ -n "$MODEL_DIR" ]; then
  [ -f "$MODEL_DIR/sp_model.h" ] || { echo "fuzz_protocol: $MODEL_DIR has no sp_model.h" >&2; exit 3; }
  fw_make fuzz/device "$WORK/device-build" MODEL_DIR="$(cd "$MODEL_DIR" && pwd)" ${PUBKEY:+PUBKEY="$PUBKEY"} &
  MAKE_PID=$!
fi
fw_make fuzz/frame "$WORK/frame-build" || { echo "fuzz_protocol: building fuzz_frame failed" >&2; exit 3; }
cp "$WORK/frame-build/frame" "$WORK/fuzz_frame"
if [ -n "$MODEL_DIR" ]; then
  wait "$MAKE_PID" || { echo "fuzz_protocol: building fuzz_device failed" >&2; exit 3; }
fi

# ---------------------------------------------------------------- 1. the input side
mkdir -p "$WORK/corpus"
# Seeds: a valid PING frame, an INFER frame, SLCAN commands.
printf '\x04\x01\x02\x01\x02\x03\x01\x05\x68\x69\x48\x55\x00' > "$WORK/corpus/ping"
printf 'O\rt6A0810300102030405\rt6A00\rV\rC\r' > "$WORK/corpus/slcan"
run_fuzzer fuzz_frame "$SECONDS_TO_RUN" corpus
echo "fuzz_protocol: fuzz_frame: no crash in ${SECONDS_TO_RUN}s"

# ---------------------------------------------------------------- 2. the device with a model
[ -n "$MODEL_DIR" ] || { echo "fuzz_protocol: no crash (work dir $WORK)"; exit 0; }
cp "$WORK/device-build/device" "$WORK/fuzz_device"
# Seeds in the harness's record format (fuzz_device.c, build_request/raw_can_frame): identity
# quaternions, one per sensor (as many as the model has; the fuzzer adapts the rest).
N="$(sed -n 's/^#define SP_N_SENSORS \([0-9]*\).*/\1/p' "$MODEL_DIR/sp_model.h")"
N="${N:-5}"
mkdir -p "$WORK/device-corpus"
Q='\x00\x40\x00\x00\x00\x00\x00\x00\x00'  # w = 1.0 (Q14), then the nudge byte
quats() { local i; for ((i = 0; i < N; i++)); do printf "$Q"; done; }
raw_set() { local i; for ((i = 0; i < N; i++)); do printf '\x85'; printf "\\x$(printf %02x "$i")"; printf "$Q"; done; }
{ printf '\x03\x08\x00\x90\x00'; quats; printf '\xa8\x00\x3c\x00\x00\xb0\x00\x01\x00'; quats;
  printf '\xb0\x00\x05\x00'; quats; printf '\x40\x00\x48\x00\x50\x00'; } > "$WORK/device-corpus/serial-session"
{ printf '\x04\x00\x00\x90\x00'; quats; printf '\xa8\x00\x3c\x00\x01'; raw_set; raw_set;
  printf '\x40\x00\xa8\x00\x3c\x00\x00\xb0\x00\x02\x00'; quats; printf '\x40\x00'; } > "$WORK/device-corpus/can-session"
printf '\x00\x10\x00\x04\x01\x02\x01\x02\x03\x01\x05\x68\x69\x48\x55\x00' > "$WORK/device-corpus/serial-raw"
printf '\x01\x10S8\rO\rt6A0810300102030405\rV\r' > "$WORK/device-corpus/slcan-raw"
if [ -n "${DEVICE_SEEDS:-}" ]; then cp "$DEVICE_SEEDS"/* "$WORK/device-corpus/"; fi
run_fuzzer fuzz_device "$DEVICE_SECONDS" device-corpus "${DEVICE_MAX_LEN:-4096}"
echo "fuzz_protocol: fuzz_device ($MODEL_DIR, $N sensors): no crash in ${DEVICE_SECONDS}s"
echo "fuzz_protocol: no crash (work dir $WORK)"
