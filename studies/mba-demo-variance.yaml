# Where the spread comes from: DP3 vs DP3+MBA on two tasks, each trained on three demo sets.
#   mbabench sweep --study mba-demo-variance --workers 1   # generates demo sets 1 and 2 first; resumable
#   mbabench report --study mba-demo-variance --format latex,markdown
#
# QUESTION: how much of a task's spread in top-5 is the demo set (which demonstrations the policy was
# trained on) rather than the training seed or the evaluation episodes, and does MBA's gain survive a
# change of demo set? The paper, like DP3, trains every seed on one demo set per task, so its ± is the
# spread over training seeds only (docs/uncertainty.md). Here each task has demo sets 0, 1, 2
# (`generate-demos --seed k`: data/metaworld/<task>.demo<k>.zarr for k > 0) crossed with training seeds
# 0, 1, 2; the report splits the variance of top-5 and of the paired Δ into demo set, training seed and
# residual (mbabench/report/variance.py) and shows the 20-episode evaluations' binomial noise beside it.
#
# TASKS: dial-turn and bin-picking, two tasks of the first CPU study where DP3 learns at this scale and
# MBA's gain differs between them; bin-picking is also the task where DP3's own users report seed-to-seed
# swings.
#
# SCHEDULE: exactly the first CPU study's DP3 grid (studies/mba-cpu.yaml): `cpu` profile, 81 epochs,
# evaluations of 20 fixed episodes at epochs 0, 16, 32, 48, 64, 80, no rollout videos. Its demo-set-0 runs
# of these two tasks (12) are taken from its committed summary (`reuse`, a row without a demo seed being
# demo set 0's) and never re-run: 24 new runs. At that study's measured times (DP3 ~22 min, DP3+MBA
# ~38 min per run on a dedicated core) that is ~12 core-hours. Do not change the schedule or the
# overrides while the study has runs.
name: mba-demo-variance
description: >
  DP3 vs DP3+MBA on dial-turn and bin-picking, demo sets 0, 1, 2 x training seeds 0, 1, 2, cpu profile,
  81 epochs, six 20-episode evaluations: the variance of top-5 and of MBA's gain split into demo set,
  training seed and residual.
profile: cpu
out: results/mba-demo-variance
reuse: [results/mba-cpu/summary.parquet]
overrides:
  eval.episodes: 20
  eval.video_episodes: 0
grids:
  - tasks: [metaworld/dial-turn, metaworld/bin-picking]
    policies: [dp3, dp3_mba]
    seeds: [0, 1, 2]
    demo_seeds: [0, 1, 2]
    overrides:
      training.num_epochs: 81
      eval.rollout_every: 16
