#!/usr/bin/env bash
# CI's wheel smoke test: build lbdrake's wheel, install it (with its dependencies) into a fresh
# virtual environment outside the checkout, and run a short packaged scenario from another
# folder: the models and scenario files must come from the installed package.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
base=$(.venv/bin/python -c 'import sys; print(sys._base_executable)')
.venv/bin/python -m pip wheel --quiet --no-deps --wheel-dir "$work/dist" .
"$base" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install --quiet "$work"/dist/lbdrake-*.whl
cd "$work"
"$work/venv/bin/python" - "$work" <<'PY'
import sys
import lbdrake
assert lbdrake.__file__.startswith(sys.argv[1] + "/venv/"), lbdrake.__file__
PY
"$work/venv/bin/lbdrake" run package://lbdrake/diagrams/blind_corner.yaml --scenario condition_3 \
  --set 'simulation.duration_s: 0.5' --out run
test -s run/summary.json && test -s run/replay.html
echo "wheel smoke test: passed ($(ls "$work"/dist))"
