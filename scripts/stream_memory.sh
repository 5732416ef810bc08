#!/usr/bin/env bash
# Peak memory of `aftvo fuse --stream` over 10 minutes and over an hour of six-camera input: a
# stream whose memory stays bounded has the same peak for both. Prints both figures and the
# time each took. Usage: scripts/stream_memory.sh [BINARY]   (default target/release/aftvo)
set -euo pipefail
bin="${1:-target/release/aftvo}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$bin" synth --preset nuscenes --sequences 3 --seconds 20 --seed 1 --conditions daylight=1 \
  --split train=0.34,val=0.33,test=0.33 --out "$work/train" 2>/dev/null
cat > "$work/tiny.toml" <<'TOML'
[model]
d_model = 32
d_ff = 64
n_heads = 2
encoder_layers = 1
decoder_layers = 1
[train]
epochs = 1
windows_per_epoch = 16
batch_size = 8
TOML
"$bin" train aft --data "$work/train" --config "$work/tiny.toml" --out "$work/run" 2>/dev/null
"$bin" synth --preset nuscenes --sequences 1 --seconds 3600 --seed 2 --conditions daylight=1 \
  --split test=1 --out "$work/hour" 2>/dev/null
ms="$(ls "$work"/hour/*/measurements.jsonl)"
total=$(wc -l < "$ms")
head -n $((total / 6)) "$ms" > "$work/ten_minutes.jsonl"
for input in "$work/ten_minutes.jsonl" "$ms"; do
  n=$(wc -l < "$input")
  /usr/bin/time -f "%M %e" -o "$work/time.txt" \
    "$bin" fuse --run "$work/run" --stream --queries 10hz --out "$work/out.tum" < "$input" 2>/dev/null
  read -r kb secs < "$work/time.txt"
  poses=$(wc -l < "$work/out.tum")
  echo "$n measurements -> $poses poses: peak RSS $((kb / 1024)) MiB, ${secs} s"
done
