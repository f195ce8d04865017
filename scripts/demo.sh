#!/usr/bin/env bash
# The demo: generate a SCAND-format bag of a sidewalk with real pedestrians (cut from
# ../shared/data/vtest.avi), build it with two local workers on the embedded CPU models
# (labels, then person-object, appearance and contrast pairs over zenoh on loopback), export
# the pairs as PNGs, write the QA report and score the recorded trajectories, print where
# everything is. No GPU, no downloads beyond the package
# registries.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
out=${SALSA_DEMO_OUT:-demo-out}
seconds=${SALSA_DEMO_SECONDS:-10}
mkdir -p "$out"
bag="$out/sidewalk-jackal.bag"
if [ ! -f "$bag" ]; then
  echo "demo: generating $bag (${seconds} s: 30 Hz camera, 10 Hz VLP-16, 50 Hz odometry, lz4)" >&2
  .venv/bin/python -m salsa_testkit.scandgen "$bag" --robot jackal --scenario sidewalk --seconds "$seconds" \
    --compression lz4 --camera-rate 30 --noise 0.01 >/dev/null
fi
echo "demo: salsa build with 2 local workers (CPU models; about a minute)" >&2
./target/release/salsa build "$bag" --out "$out/dataset" --workers 2 --config scripts/demo.toml
rm -rf "$out/export"
./target/release/salsa export "$out/dataset" --out "$out/export" >/dev/null
echo
echo "first frames (salsa inspect frames $out/dataset):"
./target/release/salsa inspect frames "$out/dataset" | head -n 4
echo "..."
echo "first pairs (salsa inspect pairs $out/dataset):"
./target/release/salsa inspect pairs "$out/dataset" | head -n 4
echo "..."
echo
./target/release/salsa eval --dataset "$out/dataset" --out "$out/eval-recorded.json"
echo
# A failed check (say, a category with no pair in so short a bag) is in the report, not a demo failure.
./target/release/salsa report "$out/dataset" --out "$out/report" || true
echo
echo "dataset: $out/dataset/frames.mcap and $out/dataset/pairs.mcap  (open them in Foxglove)"
echo "export:  $out/export/<pair_id>/{original,edited,mask}.png + pair.json ($(ls "$out/export" | wc -l) pairs)"
echo "report:  $out/report/index.html (and report.json)"
