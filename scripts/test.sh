#!/usr/bin/env bash
# The test command of the README: Rust core tests, the wheel built and installed, pytest.
# Run from the repository root: `bash scripts/test.sh`.
set -euo pipefail
PY="${PYTHON:-python3}"
# A PYTHON given as a path (e.g. venv/bin/python) is relative to where the command was run;
# make it absolute before the script changes directory (it runs pytest from tests/).
case "$PY" in */*) PY="$(cd "$(dirname "$PY")" && pwd)/$(basename "$PY")" ;; esac
cd "$(dirname "$0")/.."

echo "== cargo test (k2pi-core)"
cargo test --release --locked

echo "== build and install the wheel with its test extras"
"$PY" -m pip install --quiet --disable-pip-version-check ".[test]"

echo "== pytest (against the installed wheel)"
# Run from tests/ so that the source tree's python/ cannot shadow the installed package.
cd tests
"$PY" -m pytest -q "$@"
