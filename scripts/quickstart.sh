#!/usr/bin/env bash
# The quickstart slice (smoke scale): demos for one MetaWorld task, then their summary.
set -euo pipefail
PY=${PY:-.venv/bin/python}
$PY -m mbabench generate-demos --tasks metaworld/drawer-open --episodes 2 --out data/quickstart
