#!/usr/bin/env bash
# The quickstart slice at the smoke profile on one MetaWorld task: demos -> sweep (DP3 and DP3+MBA,
# seed 0) -> report printed to the terminal. Re-running it resumes: finished steps are skipped.
set -euo pipefail
PY=${PY:-.venv/bin/python}
TASK=${TASK:-metaworld/reach}
OUT=${OUT:-results/quickstart}
$PY -m mbabench generate-demos --tasks "$TASK" --out data
$PY -m mbabench sweep --tasks "$TASK" --policies dp3,dp3_mba --seeds 0 --profile smoke --out "$OUT" --demos data
$PY -m mbabench report --results "$OUT" --format markdown --out "$OUT/report"
cat "$OUT/report/table2.md"
