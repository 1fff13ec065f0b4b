#!/usr/bin/env bash
# Start the emulated host device for the demo's MLP and verify it over its serial (pty) link.
set -euo pipefail
out="$1"
log="$out/device.log"
sparsepose device start --target host --link serial --model "$out/mlp.spz" --build-dir "$out/device" >"$log" 2>&1 &
dev=$!
# SIGTERM, not SIGINT: background jobs of a non-interactive shell ignore SIGINT.
trap 'kill -TERM $dev 2>/dev/null || true; wait $dev 2>/dev/null || true' EXIT
url=""
for _ in $(seq 1 600); do  # the first start builds the firmware: allow up to 60 s
  url=$(head -n 1 "$log" 2>/dev/null | grep -E '^(/dev/|socket://)' || true)
  [ -n "$url" ] && break
  kill -0 $dev 2>/dev/null || { cat "$log"; echo "device did not start" >&2; exit 1; }
  sleep 0.1
done
[ -n "$url" ] || { cat "$log"; echo "device printed no URL within 60 s" >&2; exit 1; }
echo "device at $url"
sparsepose device info "$url"
sparsepose verify "$url" --model "$out/mlp.spz" --data "$out/synth.spd" --frames 500 --junit "$out/verify.xml" --force
