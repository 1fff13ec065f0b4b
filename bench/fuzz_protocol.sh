#!/usr/bin/env bash
# Fuzz the firmware's protocol input side (frame receiver/parser, SLCAN, ISO-TP) with libFuzzer
# under ASan + UBSan for a bounded time.  Usage: bench/fuzz_protocol.sh [SECONDS=60] [WORKDIR]
# Exit 0 when no crash was found; a crash leaves its input in WORKDIR (crash-*).
set -euo pipefail
SECONDS_TO_RUN="${1:-60}"
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
WORK="${2:-$(mktemp -d "${TMPDIR:-/tmp}/sparsepose-fuzz.XXXXXX")}"
CLANG="${CLANG:-clang}"
command -v "$CLANG" >/dev/null || { echo "fuzz_protocol: $CLANG not found" >&2; exit 3; }
mkdir -p "$WORK/corpus"
FW="$ROOT/firmware"
"$CLANG" -std=c99 -g -O1 -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all \
  -Wall -Wextra -Werror -I"$FW/include" "$FW/fuzz/fuzz_frame.c" "$FW/src/crc16.c" "$FW/src/cobs.c" \
  "$FW/src/protocol.c" "$FW/src/isotp.c" "$FW/src/slcan.c" -o "$WORK/fuzz_frame"
# Seeds: a valid PING frame, an INFER frame, SLCAN commands.
printf '\x04\x01\x02\x01\x02\x03\x01\x05\x68\x69\x48\x55\x00' > "$WORK/corpus/ping"
printf 'O\rt6A0810300102030405\rt6A00\rV\rC\r' > "$WORK/corpus/slcan"
cd "$WORK"
./fuzz_frame -max_total_time="$SECONDS_TO_RUN" -max_len=4096 -timeout=5 -print_final_stats=1 corpus 2>&1 | tail -n 15
echo "fuzz_protocol: no crash in ${SECONDS_TO_RUN}s (work dir $WORK)"
