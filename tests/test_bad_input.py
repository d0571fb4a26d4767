"""Bad input, verb by verb: each case runs the real command line in this process (`mbabench.cli.main`)
inside a workspace of pre-existing files (demo store, a finished run, a results tree, a summary, a study
file) and must exit non-zero with one line naming the problem, print no traceback, and leave every
file it found exactly as it was. Nothing here trains: every case is refused while parsing and checking,
except the full-disk ones, which only show when a file is written (one expert episode, one report).

The write faults (read-only file system, full disk) are made by failing the system calls for one folder,
because a test running as root writes through `chmod`."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import os
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from mbabench import constants as C
from mbabench.io import write_json
from mbabench.profiles import PROFILES, profile_to_dict
from mbabench.results import RunKey, RunResult, append_evals, append_train_log

TASK = "metaworld/drawer-open"
RUN = RunKey(TASK, "dp3", "smoke", 0)


def _finished_run(out: Path, key: RunKey = RUN) -> Path:
    """A finished run folder as `train` leaves it (the checkpoint's bytes are never loaded here)."""
    folder = key.folder(out)
    folder.mkdir(parents=True)
    write_json(folder / C.RUN_CONFIG, {"task": key.task, "policy": key.policy, "seed": key.seed, "code_version": "t",
                                       "suite_version": 1, "profile": profile_to_dict(PROFILES[key.profile])})
    append_train_log(folder, [dict(epoch=0, step=8, loss=1.0, loss_action=1.0, loss_object=float("nan"), lr=1e-4,
                                   epoch_time_s=1.0, wall_time_s=1.0)])
    append_evals(folder, [dict(epoch=0, step=8, success_rate=0.5, n_episodes=2, mean_return=0.0, top5_so_far=0.5,
                               eval_time_s=1.0, protocol="mbabench", val_action_mse=0.1)])
    (folder / C.RUN_CHECKPOINT).write_bytes(b"state dicts of a finished run")
    RunResult(key.task, key.policy, key.profile, key.seed, .5, .5, .5, 0, 1, 2, 2.0, "t", 1).write(folder)
    return folder


def _store(data: Path, nan_action: bool = False) -> None:
    from mbabench.demos.store import store_path, write_store

    rng = np.random.default_rng(0)
    episodes = [{"point_cloud": rng.standard_normal((20, 32, 6)).astype(np.float32),
                 "img": np.zeros((20, 84, 84, 3), np.uint8), "state": rng.standard_normal((20, 9)).astype(np.float32),
                 "action": rng.uniform(-1, 1, (20, 4)).astype(np.float32),
                 "object_pose": np.tile(np.float32([0, 0, 0, 1, 0, 0, 0]), (20, 1))} for _ in range(3)]
    if nan_action:
        episodes[1]["action"][5, 2] = np.nan
    write_store(store_path(data, TASK), episodes, {"task": TASK})


def _trained_expert(ws: Path) -> str:
    """A DexArt expert folder as `train-expert` leaves it (its bytes are never loaded here)."""
    folder = ws / "experts" / "dexart" / "laptop"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ppo_policy.pt").write_bytes(b"hours of PPO")
    return ""


def _store_as(ws: Path, task: str) -> str:
    """A demo folder whose store for `task` holds another task's demos (copied under the wrong name)."""
    import shutil

    from mbabench.demos.store import store_path

    data = ws / "renamed"
    if not data.exists():
        shutil.copytree(store_path(ws / "data", TASK), store_path(data, task))
    return str(data)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("ws")
    _store(ws / "data")
    _store(ws / "nan-data", nan_action=True)
    _finished_run(ws / "runs")
    results = ws / "results"
    _finished_run(results)
    _finished_run(results, RunKey(TASK, "dp3_mba", "smoke", 0))
    from mbabench.report import summarize

    summary = summarize(results)
    summary.to_parquet(ws / "summary.parquet")
    summary.assign(top5_pct=summary["top5_pct"].map(str)).to_parquet(ws / "text-summary.parquet")
    summary.drop(columns=["top5_pct"]).to_parquet(ws / "short-summary.parquet")
    (ws / "not-parquet.parquet").write_text("a,b\n1,2\n")
    import pandas as pd

    pd.concat([summary, summary.iloc[:1]]).to_parquet(ws / "twice-summary.parquet")
    summary.assign(task="metaworld/nosuch").to_parquet(ws / "task-summary.parquet")
    (ws / "a-file").write_text("a regular file where a folder is expected")
    (ws / "ro").mkdir()
    (ws / "full").mkdir()
    (ws / "studies").mkdir()
    (ws / "studies" / "binary.yaml").write_bytes(b"\xff\xfe\x00garbage")
    (ws / "studies" / "broken.yaml").write_text("name: broken\ngrids: [\n")
    (ws / "studies" / "extra.yaml").write_text("name: extra\nprofile: smoke\nout: r\ngrids: []\ncolour: blue\n")
    (ws / "studies" / "badlr.yaml").write_text("name: badlr\nprofile: smoke\nout: r\noverrides: {training.lr: .nan}\n"
                                               f"grids: [{{tasks: [{TASK}], policies: [dp3], seeds: [0]}}]\n")
    (ws / "studies" / "twice.yaml").write_text(f"name: twice\nprofile: smoke\nprofile: paper\n"
                                               f"grids: [{{tasks: [{TASK}], policies: [dp3], seeds: [0]}}]\n")
    (ws / "studies" / "outint.yaml").write_text("name: outint\nprofile: smoke\nout: 5\n"
                                                f"grids: [{{tasks: [{TASK}], policies: [dp3], seeds: [0]}}]\n")
    return ws


# ---------------------------------------------------------------- damaged files, one folder per case
def _results_with(ws: Path, name: str, damage: Callable[[Path], None]) -> Path:
    out = ws / "damaged" / name
    if not out.exists():
        damage(_finished_run(out))
    return out


def _wrong_type(folder: Path) -> None:
    raw = (folder / C.RUN_RESULT).read_text().replace('"seed": 0', '"seed": "zero"')
    (folder / C.RUN_RESULT).write_text(raw)


def _nan_score(folder: Path) -> None:
    raw = (folder / C.RUN_RESULT).read_text().replace('"top5_success": 0.5', '"top5_success": NaN')
    (folder / C.RUN_RESULT).write_text(raw)


def _result_is_a_folder(folder: Path) -> None:
    (folder / C.RUN_RESULT).unlink()
    (folder / C.RUN_RESULT).mkdir()


def _evals_missing_a_column(folder: Path) -> None:
    import pandas as pd

    pd.read_parquet(folder / C.RUN_EVALS).drop(columns=["success_rate"]).to_parquet(folder / C.RUN_EVALS)


def _evals_text_column(folder: Path) -> None:
    import pandas as pd

    df = pd.read_parquet(folder / C.RUN_EVALS)
    df.assign(success_rate=df["success_rate"].map(str)).to_parquet(folder / C.RUN_EVALS)


def _evals_nan_rate(folder: Path) -> None:
    import pandas as pd

    pd.read_parquet(folder / C.RUN_EVALS).assign(success_rate=float("nan")).to_parquet(folder / C.RUN_EVALS)


def _config_nan_lr(folder: Path) -> None:
    (folder / C.RUN_CONFIG).write_text((folder / C.RUN_CONFIG).read_text().replace('"lr": 0.0001', '"lr": NaN'))


def _result_in_another_folder(folder: Path) -> None:
    other = RunKey(TASK, "dp3", "smoke", 1).folder(folder.parents[4])
    other.mkdir(parents=True)
    (other / C.RUN_RESULT).write_bytes((folder / C.RUN_RESULT).read_bytes())


def _unknown_task(folder: Path) -> None:
    other = RunKey("metaworld/nosuch", "dp3", "smoke", 0).folder(folder.parents[4])
    other.mkdir(parents=True)
    (other / C.RUN_RESULT).write_text((folder / C.RUN_RESULT).read_text().replace(TASK, "metaworld/nosuch"))


def _not_a_json_object(folder: Path) -> None:
    (folder / C.RUN_RESULT).write_text("[1, 2, 3]\n")


def _other_settings(folder: Path) -> None:
    (folder / C.RUN_RESULT).unlink()  # a checkpointed, unfinished run of other settings


def _not_a_run_config(folder: Path) -> None:
    (folder / C.RUN_CONFIG).write_text("{}\n")


# ---------------------------------------------------------------- write faults
def _fail_writes_under(monkeypatch, root: Path, err: int, calls=("open", "mkdir")) -> None:
    """Make the system refuse writes under `root` with `err` (EROFS, ENOSPC), as a read-only mount or
    a full disk would; reads go through."""
    root = str(root)

    def guard(name, real):
        def call(path, *args, **kwargs):
            flags = args[0] if args else kwargs.get("flags", 0)
            writing = name != "open" or flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT)
            if writing and os.path.abspath(os.fsdecode(path)).startswith(root):
                raise OSError(err, os.strerror(err), os.fsdecode(path))
            return real(path, *args, **kwargs)
        return call

    for name in calls:
        monkeypatch.setattr(os, name, guard(name, getattr(os, name)))


@dataclasses.dataclass(frozen=True)
class Case:
    id: str
    args: str
    match: str  # a regular expression the one line must contain
    setup: Callable[[Path], str] | None = None  # returns text for {dmg} in args
    fault: tuple[str, int] | None = None  # (folder under the workspace, errno) whose writes fail


ROFS, FULL = ("ro", errno.EROFS), ("full", errno.ENOSPC)
T = f"--task {TASK} --policy dp3 --profile smoke"


def dmg(damage):
    return lambda ws: str(_results_with(ws, damage.__name__.strip("_"), damage))


def dmg_run(damage):
    return lambda ws: str(RUN.folder(_results_with(ws, damage.__name__.strip("_"), damage)))


CASES = [
    # tasks
    Case("tasks-suite", "tasks --suite nosuch", "nosuch"),
    Case("tasks-group", "tasks --group impossible", "impossible"),
    Case("tasks-option", "tasks --colour red", "--colour"),
    # generate-demos
    Case("gen-nothing", "generate-demos", "give --suite or --tasks"),
    Case("gen-task", "generate-demos --tasks metaworld/nosuch", "metaworld/nosuch"),
    Case("gen-episodes-0", "generate-demos --tasks metaworld/reach --episodes 0", "--episodes must be positive"),
    Case("gen-episodes-neg", "generate-demos --tasks metaworld/reach --episodes -3", "--episodes must be positive"),
    Case("gen-episodes-text", "generate-demos --tasks metaworld/reach --episodes many", "Invalid value for '--episodes'"),
    Case("gen-workers", "generate-demos --tasks metaworld/reach --workers 0", "--workers must be positive"),
    Case("gen-seed", "generate-demos --tasks metaworld/reach --seed -1", "seed"),
    Case("gen-seed-huge", "generate-demos --tasks metaworld/reach --seed 99999999999999999999",
         "--seed must be between 0 and 2147483647"),
    Case("gen-dexart-expert", "generate-demos --tasks dexart/laptop --dexart-expert magic", "magic"),
    Case("gen-expert", "generate-demos --tasks metaworld/reach --expert nosuch_kind", "nosuch_kind"),
    Case("gen-out-file", "generate-demos --tasks metaworld/reach --out {ws}/a-file", "a-file is a file"),
    Case("gen-out-under-file", "generate-demos --tasks metaworld/reach --out {ws}/a-file/data", "a-file is a file"),
    Case("gen-out-rofs", "generate-demos --tasks metaworld/reach --out {ws}/ro/data", "cannot write .*read-only", fault=ROFS),
    # train-expert
    Case("imp-format", "import-demos --from {ws} --task metaworld/reach --format hdf5", "unknown --format 'hdf5'"),
    Case("imp-policies-empty", "import-demos --from {ws} --task metaworld/reach --policies ,", "empty list ','"),
    Case("imp-policies-trailing", "import-demos --from {ws}/data --task metaworld/reach --policies dp3_ --out {ws}/imp",
         "unknown policy 'dp3_'"),
    Case("imp-policies-unknown", "import-demos --from {ws} --task metaworld/reach --policies dp3,dp5",
         "unknown policy 'dp5'; valid: dp, dp_mba, dp3, dp3_mba"),
    Case("exp-format", "export-demos --tasks metaworld/reach --format hdf5 --out {ws}/lr", "unknown --format 'hdf5'"),
    Case("texp-metaworld", "train-expert --task metaworld/reach", "metaworld/reach"),
    Case("texp-demos-empty", "train-expert --task adroit/door --profile smoke --demos {ws}/empty.npz --out {ws}/experts-e",
         "empty.npz: not a readable .npz of demos", setup=lambda ws: (ws / "empty.npz").write_bytes(b"") or ""),
    Case("texp-no-resume-trained", "train-expert --task dexart/laptop --profile smoke --no-resume --out {ws}/experts",
         r"experts/dexart/laptop holds an expert's checkpoint \(ppo_policy.pt, trained or part-trained\); --no-resume keeps it",
         setup=lambda ws: _trained_expert(ws)),
    Case("texp-overwrite-alone", "train-expert --task dexart/laptop --overwrite --out {ws}/experts", "--overwrite .*--no-resume"),
    Case("texp-vrl3-timesteps", "train-expert --task adroit/door --timesteps 10",
         r"ppo.total_timesteps \(or --timesteps\): a setting of the PPO \(DexArt\) expert; adroit/door trains the VRL3"),
    Case("texp-ppo-frames", "train-expert --task dexart/laptop --frames 10", r"vrl3.frames \(or --frames\): a setting of the VRL3"),
    Case("texp-both", "train-expert --task adroit/door --frames 1 --timesteps 1", "--set ppo.total_timesteps"),
    Case("texp-warm-start", "train-expert --task adroit/door --warm-start 3", r"ppo.warm_start_episodes \(or --warm-start\)"),
    Case("texp-set-suite", "train-expert --task adroit/door --set ppo.warm_start_dagger_rounds=6 --out {ws}/experts",
         "whose settings are vrl3.FIELD"),
    Case("texp-set-section", "train-expert --task dexart/laptop --set training.lr=1 --out {ws}/experts",
         "--set training.lr: dexart/laptop trains the PPO"),
    Case("texp-set-field", "train-expert --task dexart/laptop --set ppo.dagger_rounds=6 --out {ws}/experts",
         "override ppo.dagger_rounds: unknown field 'dagger_rounds'"),
    Case("texp-set-type", "train-expert --task dexart/laptop --set ppo.n_envs=two --out {ws}/experts",
         "override ppo.n_envs='two': expected int"),
    Case("texp-set-lr", "train-expert --task dexart/laptop --set ppo.learning_rate=nan --out {ws}/experts",
         "ppo.learning_rate must be a finite number > 0, got nan"),
    Case("texp-set-rule", "train-expert --task dexart/laptop --profile smoke --set ppo.batch_size=500 --out {ws}/experts",
         r"ppo.batch_size \(500\) must be <= ppo.n_envs x ppo.n_steps \(128\)"),
    Case("texp-set-vrl3", "train-expert --task adroit/door --set vrl3.min_replay_steps=200000 --out {ws}/experts",
         r"vrl3.min_replay_steps \(200000\) must be <= vrl3.replay_size"),
    Case("texp-demos-ppo", "train-expert --task dexart/laptop --demos {ws}/none.npz --out {ws}/experts",
         "--demos: the ppo expert of dexart/laptop takes none"),
    Case("texp-encoder", "train-expert --task adroit/door --encoder {ws}/none.pt --out {ws}/experts", "none.pt"),
    Case("texp-encoder-empty", "train-expert --task adroit/door --profile smoke --encoder {ws}/empty.pt --out {ws}/experts-e",
         "corrupt or not a mbabench checkpoint: .*empty.pt", setup=lambda ws: (ws / "empty.pt").write_bytes(b"") or ""),
    Case("texp-bc-weight", "train-expert --task adroit/door --stage2-bc-weight nan --out {ws}/experts",
         "vrl3.stage2_bc_weight must be a finite number >= 0, got nan"),
    Case("texp-device", "train-expert --task dexart/laptop --device tpu --out {ws}/experts", "tpu"),
    Case("texp-profile", "train-expert --task adroit/door --profile huge --out {ws}/experts", "huge"),
    Case("texp-out-file", "train-expert --task adroit/door --out {ws}/a-file/x", "a-file is a file"),
    Case("texp-out-rofs", "train-expert --task dexart/laptop --out {ws}/ro/experts", "cannot write .*read-only", fault=ROFS),
    # eval-expert
    Case("eexp-task", "eval-expert --task nosuch/x", "nosuch/x"),
    Case("eexp-episodes", "eval-expert --task metaworld/reach --episodes 0", "episodes"),
    Case("eexp-expert", "eval-expert --task metaworld/reach --expert wizard", "wizard"),
    Case("eexp-seed", "eval-expert --task metaworld/reach --seed -1", "seed"),
    Case("eexp-out-folder", "eval-expert --task metaworld/reach --out {ws}/ro", "is a folder"),
    Case("eexp-out-rofs", "eval-expert --task metaworld/reach --out {ws}/ro/e.parquet", "cannot write .*read-only", fault=ROFS),
    Case("eexp-out-full", "eval-expert --task metaworld/reach --episodes 1 --out {ws}/full/e.parquet", "no space left", fault=FULL),
    # train
    Case("train-policy", f"train --task {TASK} --policy dp4", "dp4"),
    Case("train-task", "train --task metaworld/nosuch --policy dp3", "metaworld/nosuch"),
    Case("train-seed", f"train {T} --seed -1", "--seed must be between"),
    Case("train-profile", f"train --task {TASK} --policy dp3 --profile gpu", "unknown profile 'gpu'"),
    Case("train-lr-nan", f"train {T} --set training.lr=nan", "training.lr must be a finite number > 0, got nan"),
    Case("train-lr-inf", f"train {T} --set training.lr=inf", "training.lr must be a finite number > 0"),
    Case("train-betas", f"train {T} --set training.betas=[2,0.999]", r"training.betas must be a finite number in \[0, 1\)"),
    Case("train-eps", f"train {T} --set training.eps=-1", "training.eps must be a finite number > 0"),
    Case("train-action-steps", f"train {T} --set dp3.n_action_steps=100", r"dp3.n_action_steps \(100\) must be <="),
    Case("train-obs-steps", f"train {T} --set dp3.n_obs_steps=0", "dp3.n_obs_steps must be an integer >= 1"),
    Case("train-horizon", f"train {T} --set dp3.horizon=9", r"dp3.horizon \(9\) must be divisible by 2"),
    Case("train-epochs", f"train {T} --set training.num_epochs=0", "training.num_epochs must be an integer >= 1"),
    Case("train-ema", f"train {T} --set training.ema_max_decay=2", "training.ema_max_decay"),
    Case("train-groups", f"train {T} --set dp3.unet.n_groups=0", "dp3.unet.n_groups must be an integer >= 1"),
    Case("train-crop", f"train --task {TASK} --policy dp --profile smoke --set dp.crop_size=100", "crop_size"),
    Case("train-video-size", f"train {T} --set eval.video_size=15", "eval.video_size must be an even integer"),
    Case("train-field", f"train {T} --set training.epochs=3", "unknown field 'epochs'"),
    Case("train-set-syntax", f"train {T} --set training.lr", "expected FIELD=VALUE"),
    Case("train-set-name", f"train {T} --set name=x", "profile name is fixed"),
    Case("train-set-type", f"train {T} --set training.batch_size=big", "expected int"),
    Case("train-batch-huge", f"train {T} --set training.batch_size=100000000000000000000000",
         "training.batch_size must be at most 2147483647"),
    Case("train-overwrite-batch-huge", f"train {T} --no-resume --overwrite --out {{ws}}/runs --demos {{ws}}/data "
         "--set training.batch_size=100000000000000000000000", "training.batch_size must be at most"),
    Case("train-empty-widths", f"train {T} --set dp3.state_mlp=", "dp3.state_mlp needs at least one entry"),
    Case("train-beta-schedule", f"train {T} --set dp3.scheduler.beta_schedule=bogus", "beta_schedule must be one of"),
    Case("train-name-too-long", f"train {T} --out {{ws}}/{'a' * 300} --demos {{ws}}/data", "file name too long"),
    Case("train-device", f"train {T} --device tpu", "unknown device 'tpu'"),
    Case("train-logger", f"train {T} --logger mlflow", "mlflow"),
    Case("train-demos", f"train {T} --demos {{ws}}/no-demos --out {{ws}}/fresh", "mbabench generate-demos --tasks"),
    Case("train-nan-demos", f"train {T} --demos {{ws}}/nan-data --out {{ws}}/fresh --device cpu",
         r"data/action holds NaN or inf values .*episode 1 at its step 5"),
    Case("train-no-resume-finished", f"train {T} --no-resume --out {{ws}}/runs --demos {{ws}}/data",
         "holds a finished run .*add --overwrite"),
    Case("train-overwrite-bad-setting", f"train {T} --no-resume --overwrite --out {{ws}}/runs --demos {{ws}}/data "
         "--set dp3.n_action_steps=100", r"dp3.n_action_steps \(100\)"),
    Case("train-overwrite-no-demos", f"train {T} --no-resume --overwrite --out {{ws}}/runs --demos {{ws}}/no-demos",
         "mbabench generate-demos"),
    Case("train-overwrite-alone", f"train {T} --overwrite --out {{ws}}/runs --demos {{ws}}/data", "--overwrite .*--no-resume"),
    Case("train-other-settings", f"train {T} --out {{dmg}} --demos {{ws}}/data --set training.lr=0.001",
         "used other settings", setup=dmg(_other_settings)),
    Case("train-out-under-file", f"train {T} --out {{ws}}/a-file/runs --demos {{ws}}/data", "a-file is a file"),
    Case("train-out-rofs", f"train {T} --out {{ws}}/ro/runs --demos {{ws}}/data", "cannot write .*read-only", fault=ROFS),
    # eval
    Case("eval-missing", "eval --run {ws}/nowhere", "no checkpoint.pt"),
    Case("eval-not-a-run", "eval --run {ws}/data", "no checkpoint.pt"),
    Case("eval-episodes", f"eval --run {{ws}}/runs/{TASK}/dp3/smoke/seed0 --episodes 0", "episodes must be >= 1"),
    Case("eval-episodes-huge", f"eval --run {{ws}}/runs/{TASK}/dp3/smoke/seed0 --episodes 99999999999999999999",
         "--episodes must be at most 2147483647"),
    Case("eval-set-training", f"eval --run {{ws}}/runs/{TASK}/dp3/smoke/seed0 --set training.lr=1", "eval.\\*"),
    Case("eval-protocol", f"eval --run {{ws}}/runs/{TASK}/dp3/smoke/seed0 --protocol dp4", "dp4"),
    Case("eval-corrupt-checkpoint", f"eval --run {{ws}}/runs/{TASK}/dp3/smoke/seed0 --device cpu", "checkpoint"),
    Case("eval-config", "eval --run {dmg} --device cpu", "not a run configuration", setup=dmg_run(_not_a_run_config)),
    Case("eval-config-nan", "eval --run {dmg} --device cpu", r"config.json: training.lr must be a finite number",
         setup=dmg_run(_config_nan_lr)),
    Case("train-config-nan", f"train {T} --out {{dmg}} --demos {{ws}}/data", r"config.json: training.lr must be a finite",
         setup=dmg(_config_nan_lr)),
    Case("train-store-of-another-task", "train --task metaworld/reach --policy dp3 --profile smoke --demos {dmg} --device cpu",
         "holds demos of metaworld/drawer-open, not metaworld/reach", setup=lambda ws: _store_as(ws, "metaworld/reach")),
    Case("eval-video-rofs", f"eval --run {{ws}}/ro/{TASK}/dp3/smoke/seed0 --video --device cpu", "cannot write .*read-only",
         setup=lambda ws: str(_finished_run(ws / "ro") if not RUN.folder(ws / "ro").exists() else ""), fault=ROFS),
    # sweep
    Case("sweep-policies", f"sweep --tasks {TASK} --policies dp4 --dry-run", "dp4"),
    Case("sweep-seeds", f"sweep --tasks {TASK} --seeds 3-1 --dry-run", "3-1"),
    Case("sweep-seeds-huge", f"sweep --tasks {TASK} --seeds 0-100000000 --dry-run", "more than 1000 seeds"),
    Case("sweep-seeds-big", f"sweep --tasks {TASK} --seeds 4294967296 --dry-run", "--seeds takes integers from 0 to 4294967295"),
    Case("sweep-workers", f"sweep --tasks {TASK} --workers 0 --dry-run", "workers"),
    Case("sweep-retries", f"sweep --tasks {TASK} --retries -1 --dry-run", "retries"),
    Case("sweep-executor", f"sweep --tasks {TASK} --executor kubernetes --dry-run", "unknown executor .kubernetes."),
    Case("sweep-lr", f"sweep --tasks {TASK} --set training.lr=nan --dry-run", "training.lr must be a finite number"),
    Case("sweep-action-steps", f"sweep --tasks {TASK} --set dp.n_action_steps=16 --out {{ws}}/sw --no-generate",
         r"dp.n_action_steps \(16\) must be <="),
    Case("sweep-study", "sweep --study nosuch --dry-run", "nosuch"),
    Case("sweep-study-suite", "sweep --study {ws}/studies/extra.yaml --suite metaworld --dry-run", "--study fixes"),
    Case("sweep-study-binary", "sweep --study {ws}/studies/binary.yaml --dry-run", "is not text"),
    Case("sweep-study-yaml", "sweep --study {ws}/studies/broken.yaml --dry-run", "broken.yaml"),
    Case("sweep-study-key", "sweep --study {ws}/studies/extra.yaml --dry-run", "colour"),
    Case("sweep-study-twice", "sweep --study {ws}/studies/twice.yaml --dry-run", r"not valid YAML \(line 3\): key 'profile' given twice"),
    Case("sweep-study-out", "sweep --study {ws}/studies/outint.yaml --dry-run", "'out' must be a folder path, got 5"),
    Case("sweep-cpus-nan", f"sweep --tasks {TASK} --executor slurm --cpus-per-run nan --dry-run",
         "--cpus-per-run must be a positive number, got nan"),
    Case("sweep-cpus-inf", f"sweep --tasks {TASK} --executor ray --cpus-per-run inf --dry-run", "--cpus-per-run must be"),
    Case("sweep-study-lr", "sweep --study {ws}/studies/badlr.yaml --dry-run", "training.lr must be a finite number"),
    Case("sweep-other-settings", f"sweep --tasks {TASK} --policies dp3 --seeds 0 --profile smoke --out {{ws}}/results "
         "--set training.lr=0.001 --dry-run", "other settings"),
    Case("sweep-out-under-file", f"sweep --tasks {TASK} --policies dp3 --seeds 0 --profile smoke --out {{ws}}/a-file/r "
         "--no-generate", "a-file is a file"),
    Case("sweep-out-rofs", f"sweep --tasks {TASK} --policies dp3 --seeds 0 --profile smoke --out {{ws}}/ro/r --no-generate",
         "cannot write .*read-only", fault=ROFS),
    # report
    Case("report-results", "report --results {ws}/nowhere", "results folder not found"),
    Case("report-empty", "report --results {ws}/data", "no finished run"),
    Case("report-format", "report --results {ws}/results --format docx", "docx"),
    Case("report-paper-only", "report --paper-only --no-paper", "--paper-only"),
    Case("report-both", "report --from-summary {ws}/summary.parquet --results {ws}/results", "--from-summary replaces"),
    Case("report-summary-missing", "report --from-summary {ws}/nothing.parquet", "summary file not found"),
    Case("report-summary-text", "report --from-summary {ws}/text-summary.parquet --out {ws}/rep",
         "text-summary.parquet: column top5_pct"),
    Case("report-summary-short", "report --from-summary {ws}/short-summary.parquet --out {ws}/rep", "missing column.*top5_pct"),
    Case("report-summary-csv", "report --from-summary {ws}/not-parquet.parquet --out {ws}/rep", "not a readable Parquet"),
    Case("report-run-twice", "report --results {ws}/two-studies --out {ws}/rep", r"seed 0 \(demo set 0\) is under .* twice",
         setup=lambda ws: "" if (ws / "two-studies").exists() else
         [_finished_run(ws / "two-studies" / study) for study in ("a", "b")] and ""),
    Case("report-summary-twice", "report --from-summary {ws}/twice-summary.parquet --out {ws}/rep", "more than once"),
    Case("report-summary-task", "report --from-summary {ws}/task-summary.parquet --out {ws}/rep",
         "task 'metaworld/nosuch' is not one of"),
    Case("report-pairs-unknown", "report --results {ws}/results --pairs dp3:nosuch --out {ws}/rep-pairs", "nosuch"),
    Case("report-name-too-long", f"report --results {{ws}}/results --out {{ws}}/{'b' * 300} --format csv",
         "file name too long"),
    Case("report-summary-folder", "report --from-summary {ws}/results --out {ws}/rep", "summary file not found"),
    Case("report-result-type", "report --results {dmg}", r"result.json: field seed is 'zero'", setup=dmg(_wrong_type)),
    Case("report-result-nan", "report --results {dmg}", r"field top5_success is nan, expected a finite", setup=dmg(_nan_score)),
    Case("report-result-folder", "report --results {dmg}", "result.json is a folder", setup=dmg(_result_is_a_folder)),
    Case("report-result-list", "report --results {dmg}", "not a run result", setup=dmg(_not_a_json_object)),
    Case("report-result-moved", "report --results {dmg}", "not of the run folder it is in", setup=dmg(_result_in_another_folder)),
    Case("report-result-task", "report --results {dmg}", "task 'metaworld/nosuch' / policy 'dp3' is not one of",
         setup=dmg(_unknown_task)),
    Case("report-evals-column", "report --results {dmg}", "evals.parquet: missing column.*success_rate",
         setup=dmg(_evals_missing_a_column)),
    Case("report-evals-text", "report --results {dmg}", "evals.parquet: column success_rate", setup=dmg(_evals_text_column)),
    Case("report-evals-nan", "report --results {dmg}", r"evals.parquet: success_rate holds nan, expected success rates",
         setup=dmg(_evals_nan_rate)),
    Case("report-profile", "report --results {ws}/results --profile paper", "paper"),
    Case("report-study", "report --study nosuch", "nosuch"),
    Case("report-out-under-file", "report --results {ws}/results --out {ws}/a-file/rep", "a-file is a file"),
    Case("report-out-rofs", "report --from-summary {ws}/summary.parquet --out {ws}/ro/rep", "cannot write .*read-only",
         fault=ROFS),
    Case("report-out-full", "report --from-summary {ws}/summary.parquet --out {ws}/full/rep --format markdown",
         "cannot write .*full/rep.*no space left", fault=FULL),
    # bench
    Case("bench-demos-steps", "bench demos --steps 0", "--steps and --baseline-steps must be positive"),
    Case("bench-demos-suite", "bench demos --tasks adroit/door", "MetaWorld tasks only"),
    Case("bench-policy-config", "bench policy --config huge --out {ws}/b.json", "huge"),
    Case("bench-policy-out", "bench policy --out {ws}/a-file/b.json", "a-file is a file"),
    Case("bench-train-steps", "bench train --steps 0 --out {ws}/b.json", "--steps and --episodes must be >= 1"),
    Case("bench-train-out", "bench train --out {ws}/ro/b.json", "cannot write .*read-only", fault=ROFS),
    Case("bench-eval-run", "bench eval --run {ws}/nowhere --out {ws}/b.json", "nowhere"),
    Case("bench-verb", "bench speed", "speed"),
]


def _checksums(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    """`mbabench ARGV` in this process: (exit code, stdout + stderr)."""
    from mbabench import cli

    old = sys.argv
    sys.argv = ["mbabench", *argv]
    try:
        cli.main()
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    finally:
        sys.argv = old
    captured = capsys.readouterr()
    return code, captured.out + captured.err


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_in_one_line_and_changes_nothing(case, workspace, capsys, monkeypatch, toy_env):
    import re
    import shlex

    monkeypatch.chdir(workspace)
    monkeypatch.setenv("COLUMNS", "400")  # consoles made from here on: one line is one line, however long the path
    extra = case.setup(workspace) if case.setup else ""
    before = _checksums(workspace)
    folders = {p for p in workspace.rglob("*") if p.is_dir()}
    if case.fault:
        _fail_writes_under(monkeypatch, workspace / case.fault[0], case.fault[1],
                           calls=("open", "mkdir") if case.fault[1] == errno.EROFS else ("replace",))
    code, output = run_cli(shlex.split(case.args.format(ws=workspace, dmg=extra)), capsys)
    monkeypatch.undo()
    lines = [ln for ln in output.splitlines() if ln.strip()]
    assert code in (1, 2), (code, output)
    assert "Traceback" not in output, output
    assert len(lines) == 1, output
    assert re.search(case.match, lines[0]), (case.match, lines[0])
    after = _checksums(workspace)
    assert {k: after.get(k) for k in before} == before
    if case.fault != FULL:  # a full disk shows only at a write, after the output's folder was made
        assert {p for p in workspace.rglob("*") if p.is_dir()} <= folders  # no folder made for a refused command


def test_the_suite_covers_every_verb():
    verbs = {c.args.split()[0] if c.args.split()[0] != "bench" else " ".join(c.args.split()[:2]) for c in CASES}
    assert {"tasks", "generate-demos", "train-expert", "eval-expert", "train", "eval", "sweep", "report",
            "bench demos", "bench policy", "bench train", "bench eval"} <= verbs
    assert len(CASES) >= 60
