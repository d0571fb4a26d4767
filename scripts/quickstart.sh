#!/usr/bin/env bash
# The quickstart: demos for one easy MetaWorld task -> DP3 and DP3+MBA trained side by side at the
# `cpu` profile (seed 0, one run per core) -> the report, with the paper's numbers and each run's
# learning curve printed to the terminal. About 8 minutes on 2 free cores; both policies learn
# drawer-open (README "Status"). Re-running it resumes: finished steps are skipped.
set -euo pipefail
PY=${PY:-.venv/bin/python}
TASK=${TASK:-metaworld/drawer-open}
OUT=${OUT:-runs/quickstart}  # git-ignored: the committed results/ stays as cloned
PROFILE=${PROFILE:-cpu}
WORKERS=${WORKERS:-2}
start=$(date +%s)
$PY -m mbabench generate-demos --tasks "$TASK" --out data
$PY -m mbabench sweep --tasks "$TASK" --policies dp3,dp3_mba --seeds 0 --profile "$PROFILE" --workers "$WORKERS" --out "$OUT" --demos data
$PY -m mbabench report --results "$OUT" --format markdown --out "$OUT/report"
$PY scripts/quickstart_summary.py "$OUT" "$TASK"
echo "quickstart: $(( ($(date +%s) - start) / 60 )) min; report, learning curves (PNG) and videos under $OUT"
