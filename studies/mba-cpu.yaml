# The CPU-scale MBA study: does MBA's gain over its base policy show at `cpu` scale?
#   mbabench sweep --study mba-cpu --workers 2          # resumable: run it again after any stop
#   mbabench report --study mba-cpu --format latex,markdown
#
# PILOTED BY SEED 0 (results/README.md): the study runs seed 0 of every task first, and those runs are
# the pilot. Measured on a dedicated core: DP3 21-22 min, DP3+MBA 37.5 min per run (bin-picking), i.e.
# DP3+MBA ~25% over the ~30 core-minute budget; DP3 just off the floor on the very-hard tasks (top-5
# 10-17% on disassemble and bin-picking). The schedule below was kept (the 61-epoch fallback would put
# DP3 back near 0%); evaluations got 2.25x cheaper instead (code 786f8c0: unread frames not rendered).
# Do not change the schedule or the overrides while the study has runs: a run folder of the study must
# never hold a run trained under another schedule (`train` refuses to resume one: "different
# configuration").
#
# Why this schedule (written before the pilot; the pilot's times are above): the `cpu` profile trains 21
# epochs (~590 steps on 9 demos) with 3 evaluations of 10 episodes; there DP3 sat at 0 / 0 / 0% on two
# very-hard tasks while DP3+MBA's held-out action error still fell, i.e. 21 epochs is too short for the
# base policy. The speed targets for a whole cpu run on one core were DP3 <= 4 min and DP3+MBA <= 7 min;
# taking ~0.25 min per DP3+MBA epoch and ~1 min per 20-episode evaluation, 81 epochs (~2,300 steps, ~4x
# today's) with 6 evaluations is ~20 + 6 = ~26 min per DP3+MBA run. Evaluations at epochs 0, 16, 32, 48,
# 64, 80: six of them, so top-5 (DP3's metric, the mean of the 5 best) can leave out the untrained
# epoch-0 one. 20 episodes each (the protocol's count; fixed evaluation seeds, so the paired runs of a
# task and seed see the same 20 scenes). DP and DP+MBA cost ~2.3x DP3+MBA per epoch (ResNet-18 on
# images; speed targets 12 and 16 min), so their grid gets 41 epochs with the same six evaluations
# (0, 8, ..., 40), ~30-35 min per DP+MBA run. Estimated compute: 21 DP3 runs x ~15 min + 21 DP3+MBA x
# ~26 min + 6 DP x ~25 min + 6 DP+MBA x ~33 min = ~17 core-hours (~8.5 h on 2 cores), unmeasured; with
# the pilot's times it is ~24 core-hours.
#
# Tasks: the five where the paper's DP3 -> DP3+MBA gain is +14 to +29 points (disassemble +29,
# bin-picking +20, sweep-into +19, dial-turn +19, box-close +14), and two where the paper shows no gain,
# to check that MBA does not hurt: drawer-open (easy; 100 -> 100) and coffee-push (medium; 94 -> 93, the
# medium-group tie with the base furthest from 100 among basketball +2, coffee-push -1, sweep +3).
# DP and DP+MBA on two of them: sweep-into (the paper's largest DP gain of the seven, +40) and
# drawer-open (no gain in the paper, -6; DP already learns it at today's cpu profile, 100% at epoch 10).
name: mba-cpu
description: >
  DP3 vs DP3+MBA on seven MetaWorld tasks (five with the paper's largest DP3 gains, two without a gain)
  and DP vs DP+MBA on two of them, seeds 0, 1, 2, cpu profile, 20-episode evaluations.
profile: cpu
out: results/mba-cpu
overrides:
  eval.episodes: 20
  # No rollout videos in the study (the cpu profile writes 2 per evaluation, ~1/3 of an evaluation's
  # time); scores are identical with and without (tests/test_evaluate_video.py). For a run's videos afterwards:
  #   mbabench eval --run results/mba-cpu/<task>/<policy>/cpu/seed<k> --video --episodes 2
  eval.video_episodes: 0
grids:
  - tasks: [metaworld/disassemble, metaworld/bin-picking, metaworld/sweep-into, metaworld/dial-turn,
            metaworld/box-close, metaworld/drawer-open, metaworld/coffee-push]
    policies: [dp3, dp3_mba]
    seeds: [0, 1, 2]
    overrides:
      training.num_epochs: 81
      eval.rollout_every: 16
  - tasks: [metaworld/sweep-into, metaworld/drawer-open]
    policies: [dp, dp_mba]
    seeds: [0, 1, 2]
    overrides:
      training.num_epochs: 41
      eval.rollout_every: 8
