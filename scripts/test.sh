#!/usr/bin/env bash
# All the tests: Rust (unit, golden fixtures, property tests of the parsers) and Python
# (the CLI end to end on generated and recorded bags, against independent implementations).
#
#   bash scripts/test.sh          every test (installs torch and the production packages)
#   bash scripts/test.sh --fast   the fast tier: no torch, no npm, no network namespaces, no fresh
#                                 virtual environment (a few minutes less to set up and run)
# Other arguments go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${1:-}" = "--fast" ]; then
  shift
  bash scripts/setup.sh
  cargo test --release
  .venv/bin/python -m pytest tests -q --timeout 900 -m "not slow" "$@"
else
  bash scripts/setup.sh --production
  cargo test --release
  .venv/bin/python -m pytest tests -q --timeout 900 "$@"
fi
