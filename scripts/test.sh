#!/usr/bin/env bash
# All the tests: Rust (unit, golden fixtures, property test of the bag parser) and Python
# (the CLI end to end on generated bags, against the independent reference implementation).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh --production
cargo test --release
.venv/bin/python -m pytest tests -q "$@"
