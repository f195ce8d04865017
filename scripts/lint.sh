#!/usr/bin/env bash
# The checks CI runs before the tests: rustfmt, clippy (every target, warnings are errors),
# ruff and mypy (configured in workers/pyproject.toml), and the test kit staying out of the
# product. Needs the set-up of scripts/setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh >/dev/null
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --release --quiet -- -D warnings
.venv/bin/ruff check --config workers/pyproject.toml workers testkit tests bench scripts
(cd workers && ../.venv/bin/mypy && ../.venv/bin/mypy ../scripts/make_object_bank.py)
# Production code imports neither the test kit nor rosbags.
if grep -rnE "^\s*(from|import) (salsa_testkit|rosbags)" workers/salsa_workers; then
  echo "lint: the product imports the test kit or rosbags (above)" >&2
  exit 1
fi
echo "lint: fmt, clippy, ruff, mypy clean"
