#!/usr/bin/env bash
# The demo: generate a SCAND-format bag of a sidewalk with real pedestrians (cut from
# ../shared/data/vtest.avi), label it, print the summary and where the dataset is.
# No GPU, no downloads beyond the package registries.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
out=${SALSA_DEMO_OUT:-demo-out}
mkdir -p "$out"
bag="$out/sidewalk-jackal.bag"
if [ ! -f "$bag" ]; then
  echo "demo: generating $bag (20 s: 30 Hz camera, 10 Hz VLP-16, 50 Hz odometry, lz4)" >&2
  .venv/bin/python -m salsa_workers.scandgen "$bag" --robot jackal --scenario sidewalk --seconds 20 \
    --compression lz4 --camera-rate 30 --noise 0.01 >/dev/null
fi
./target/release/salsa label "$bag" --out "$out/dataset"
echo
echo "first frames (salsa inspect frames $out/dataset):"
./target/release/salsa inspect frames "$out/dataset" | head -n 8
echo "..."
echo "dataset: $out/dataset/frames.mcap  (salsa inspect frames|meta $out/dataset; open it in Foxglove)"
