# The headroom study: DP3 vs DP3+MBA on every MetaWorld task where the paper leaves room for a gain.
#   mbabench sweep --study mba-headroom --workers 1      # resumable: run the same command after any stop
#   mbabench report --study mba-headroom --format latex,markdown
#
# TASK RULE (fixed before any run of this study; tests/sweep/test_headroom_study.py checks the list below
# against it, computed from the paper's per-task numbers in mbabench/data/sim_results.csv):
#   every MetaWorld task where the paper's DP3 scores at most 90% (room to improve) and the paper's DP3 or
#   DP3+MBA scores above 10% (not at the floor at the paper's scale).
# That gives 22 tasks (the paper's mean DP3 -> DP3+MBA gain on them: +17.3 points, SD 19.8). Two controls
# are added, the tasks of the first CPU study where the paper shows no gain: drawer-open (100 -> 100) and
# coffee-push (94 -> 93). The pre-registered analysis and the power calculation are in results/README.md
# (`python scripts/study_design.py` recomputes both).
#
# SCHEDULE: exactly the first CPU study's DP3 grid (studies/mba-cpu.yaml): `cpu` profile, 81 epochs,
# evaluations of 20 fixed episodes at epochs 0, 16, 32, 48, 64, 80, no rollout videos. So that study's 42
# DP3 / DP3+MBA runs on its seven tasks belong to this one unchanged: they are taken from its committed
# summary (`reuse`) and never re-run. Do not change the schedule or the overrides while the study has runs.
name: mba-headroom
description: >
  DP3 vs DP3+MBA on the 22 MetaWorld tasks where the paper's DP3 leaves room for a gain, plus two no-gain
  controls, seeds 0, 1, 2, cpu profile, 81 epochs, six 20-episode evaluations (pre-registered in
  results/README.md).
profile: cpu
out: results/mba-headroom
# Finished runs of the same schedule made by an earlier study; a run listed there is done here.
reuse: [results/mba-cpu/summary.parquet]
overrides:
  eval.episodes: 20
  eval.video_episodes: 0
  training.num_epochs: 81
  eval.rollout_every: 16
grids:
  - tasks: [
      # easy
      metaworld/dial-turn, metaworld/handle-pull, metaworld/handle-pull-side, metaworld/lever-pull,
      metaworld/reach, metaworld/reach-wall, metaworld/peg-unplug-side,
      # medium
      metaworld/bin-picking, metaworld/box-close, metaworld/coffee-pull, metaworld/hammer,
      metaworld/peg-insert-side, metaworld/push-wall, metaworld/soccer, metaworld/sweep-into,
      # hard
      metaworld/hand-insert, metaworld/pick-out-of-hole, metaworld/push,
      # very hard
      metaworld/shelf-place, metaworld/disassemble, metaworld/stick-pull, metaworld/pick-place-wall]
    policies: [dp3, dp3_mba]
    seeds: [0, 1, 2]
    label: headroom       # the primary endpoint's tasks
  - tasks: [metaworld/drawer-open, metaworld/coffee-push]   # no gain in the paper; all 12 runs are mba-cpu's
    policies: [dp3, dp3_mba]
    seeds: [0, 1, 2]
    label: controls
