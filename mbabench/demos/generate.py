"""Demo generation for any suite: expert rollouts -> DP3's demo filter -> one zarr per task.

Generic over suites: it needs only `mbabench.suites.make_env`, `mbabench.experts.load_expert` and
the suite module's `keep_demo(step_infos)` (DP3's per-suite filter). Each attempt's seed is derived
from (base seed, task id, attempt index), so a task's demos never depend on which other tasks ran,
in which order, or in which worker process.

To save rendering, an attempt of an expert that acts on state only (`expert.needs_render` False:
the scripted MetaWorld policies) first runs without cameras; only if the filter would keep it is it
replayed with cameras and recorded (MuJoCo is deterministic, so the replay is the same episode; the
recorded replay's own infos decide in the end). Other experts are recorded directly.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import shutil
import time
import zlib
from concurrent.futures import ProcessPoolExecutor, wait, FIRST_COMPLETED
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from mbabench import constants as C
from mbabench.demos.partial import PartialStore, partial_path
from mbabench.demos.store import is_complete, store_path, write_store
from mbabench.errors import MbabenchError
from mbabench.io import check_writable_dir
from mbabench.tasks import TaskSpec

MAX_ATTEMPTS_PER_DEMO = 20  # give up on a task after 20 x episodes attempts (a broken expert, not bad luck)
# A suite module may lower it (`MAX_ATTEMPTS_PER_DEMO` there): 20 x 100 DexArt episodes of 250 steps
# would run for hours before a failing expert is reported.

DEXART_EXPERTS = ("auto", "ppo", "scripted")
DEXART_SCRIPTED = "dexart_scripted"  # the `expert` attribute of stores made by the scripted DexArt expert
RECORDED_KEYS = (C.POINT_CLOUD, C.IMAGE, C.DEPTH, C.AGENT_POS, C.FULL_STATE, C.OBJECT_POSE, C.IMAGINED_ROBOT)
VERSIONED_PACKAGES = ("mbabench", "numpy", "mujoco", "metaworld", "gymnasium", "gymnasium-robotics", "sapien",
                      "fpsample", "zarr", "torch")


@dataclass
class TaskReport:
    """What generating one task did (a row of the summary table, and the store's attrs)."""

    task: str
    status: str  # generated | skipped
    kept: int = 0
    attempts: int = 0
    successes: int = 0  # attempts with success on at least one step
    first_success_steps: list[int] = field(default_factory=list)
    steps: int = 0
    wall_s: float = 0.0
    expert: str = ""  # the expert that ran (the registry's, or DexArt's scripted one)

    @property
    def success_rate(self) -> float:
        return self.successes / self.attempts if self.attempts else float("nan")

    @property
    def mean_first_success(self) -> float:
        return float(np.mean(self.first_success_steps)) if self.first_success_steps else float("nan")


def demo_env_kwargs(suite) -> dict:
    """How the env of demo generation (and of eval-expert, which scores its attempts) is built: a
    suite's `DEMO_PROTOCOL` where it has one. DP3 made its DexArt demos in its fork of DexArt, with
    the relaxed success thresholds and the bucket's early stop (docs/protocol.md#dexart-in-dp3s-fork)."""
    protocol = getattr(suite, "DEMO_PROTOCOL", None)
    return {"protocol": protocol} if protocol else {}


def episode_seed(seed: int, task_id: str, attempt: int) -> int:
    """A 31-bit seed that depends only on (base seed, task, attempt)."""
    if not 0 <= int(seed) <= C.MAX_DEMO_SEED:  # the demo sets `--demo-seed` can name
        raise MbabenchError(f"--seed must be between 0 and {C.MAX_DEMO_SEED}, got {seed}")
    ss = np.random.SeedSequence([int(seed), zlib.crc32(task_id.encode()), int(attempt)])
    return int(ss.generate_state(1)[0] & 0x7FFFFFFF)


def package_versions() -> dict[str, str]:
    out = {}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def _rollout(env, expert, seed: int, steps: int, record: bool) -> tuple[list[dict], dict[str, np.ndarray] | None]:
    """One expert episode. Each recorded row is the observation the row's action was taken from."""
    obs, _ = env.reset(seed=seed)
    expert.reset()
    infos: list[dict] = []
    rows: dict[str, list] = {}
    for _ in range(steps):
        action = np.asarray(expert.act(obs), dtype=np.float32)
        if record:
            for key in RECORDED_KEYS:
                if key in obs:
                    rows.setdefault(C.ZARR_KEY[key], []).append(obs[key])
            rows.setdefault(C.ZARR_KEY[C.ACTION], []).append(action)
        obs, _, terminated, truncated, info = env.step(action)
        infos.append(info)
        if terminated or truncated:
            break
    episode = {k: np.stack(v) for k, v in rows.items()} if record else None
    return infos, episode


def _expert_checkpoint(spec: TaskSpec, expert: Path | None) -> Path | None:
    """Scripted experts take none; learned ones live in `<expert root>/<suite>/<task>/`."""
    from mbabench.experts import DEFAULT_EXPERT_DIR, expert_dir

    if spec.expert == "scripted":
        return None
    return expert_dir(expert or DEFAULT_EXPERT_DIR, spec)


def _load_agent(spec: TaskSpec, expert: Path | None, dexart_expert: str):
    """(agent, name). `expert` may name an expert kind (`--expert adroit_scripted`). DexArt may use its
    scripted expert instead of PPO: when asked, or with `auto` when no PPO checkpoint exists (there are
    no public DexArt PPO checkpoints). Adroit falls back to its scripted experts the same way when no
    VRL3 checkpoint exists (tasks.yaml `fallback_expert`)."""
    from mbabench.experts import KINDS, default_kind, load_expert, resolve_expert

    if expert is not None and str(expert) in KINDS:
        kind, agent = resolve_expert(spec, str(expert))
        return agent, kind
    if spec.suite == "adroit":
        kind = default_kind(spec, _expert_checkpoint(spec, expert))
        if kind != spec.expert:
            return resolve_expert(spec, kind)[1], kind
    if spec.suite == "dexart" and dexart_expert != "ppo":
        from mbabench.experts import dexart_scripted, ppo

        use_scripted = dexart_expert == "scripted"
        if dexart_expert == "auto":
            use_scripted = not ppo.has_checkpoint(spec, _expert_checkpoint(spec, expert))
        if use_scripted:
            return dexart_scripted.load_expert(spec), DEXART_SCRIPTED
    return load_expert(spec, _expert_checkpoint(spec, expert)), spec.expert


def _expert_fingerprint(spec: TaskSpec, expert: Path | None, kind: str) -> str | None:
    """SHA-256 of a learned expert's files (the checkpoint and the settings/statistics beside it); None
    for a scripted expert. A store, or a killed run's kept episodes, is only taken up again by the
    same expert: a retrained checkpoint under the same name must not mix its episodes with the old one's."""
    from mbabench.experts import KINDS, LEARNED, find_checkpoint

    if kind not in LEARNED:
        return None
    # `--expert vrl3` (a kind name) loads the default folder's checkpoint, as `_load_agent` does
    where = None if expert is not None and str(expert) in KINDS else _expert_checkpoint(spec, expert)
    checkpoint = find_checkpoint(spec, where, LEARNED[kind], kind)
    files = [checkpoint, *sorted(p for p in checkpoint.parent.iterdir()
                                 if p.is_file() and p.suffix in (".json", ".npz") and not p.name.startswith("."))]
    digest = hashlib.sha256()
    for path in files:
        digest.update(path.name.encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def generate_task(spec: TaskSpec, episodes: int, seed: int = 0, out: Path = Path("data"), expert: Path | None = None,
                  filter_demos: bool = True, progress: Callable[[str, int, int], None] | None = None,
                  dexart_expert: str = "auto", resume: bool = True) -> TaskReport:
    """Generate and write the store of one task; `progress(task_id, kept, attempts)` after each attempt.

    Kept episodes are saved as they come (`demos.partial`): with `resume`, a killed run's episodes are
    taken up again and generation goes on at its next attempt."""
    from mbabench.suites import make_env, suite_module

    start = time.perf_counter()
    suite = suite_module(spec)
    agent, agent_name = _load_agent(spec, expert, dexart_expert)
    # Probing without cameras only works for experts that act on state (scripted); learned experts
    # that act on pixels or point clouds (VRL3, PPO) are rolled out with cameras from the start.
    env_kwargs = demo_env_kwargs(suite)
    path = store_path(out, spec.id, seed)
    fingerprint = _expert_fingerprint(spec, expert, agent_name)
    settings = {"format": 1, "task": spec.id, "episodes": int(episodes), "seed": int(seed),
                "filter": bool(filter_demos), "expert": agent_name,
                "suite_version": C.SUITE_VERSION[spec.suite], **env_kwargs}
    if fingerprint is not None:  # scripted experts' settings stay as they were (their partial folders stay valid)
        settings["expert_sha256"] = fingerprint
    partial = PartialStore(path, settings)
    if not resume:
        partial.clear()
    state = partial.resume()
    # A generation asked for fewer episodes than are kept (or for as many, after further failed attempts)
    # is cut back to where a run with that count would have stopped: the same store, statistics included.
    cut = len(state.episodes) >= episodes and state.cut_to(episodes)
    if not cut and len(state.episodes) > episodes:  # a folder from before the marks: no way to cut it back
        raise MbabenchError(f"{spec.id}: {partial.folder} already holds {len(state.episodes)} kept episodes, more than "
                            f"--episodes {episodes}; give --episodes {len(state.episodes)} or more, or delete that "
                            "folder to start over")
    _refuse_a_store_too_big_for_memory(spec, state.episodes, episodes)
    probe_env = make_env(spec, render=False, **env_kwargs) if not getattr(agent, "needs_render", True) else None
    env = make_env(spec, render=True, **env_kwargs)
    report = TaskReport(task=spec.id, status="generated", expert=agent_name)
    max_attempts = getattr(suite, "MAX_ATTEMPTS_PER_DEMO", MAX_ATTEMPTS_PER_DEMO) * episodes
    try:
        while len(state.episodes) < episodes:
            if state.attempts >= max_attempts:
                raise MbabenchError(
                    f"{spec.id}: only {len(state.episodes)} of {episodes} expert episodes passed the demo filter in "
                    f"{state.attempts} attempts (expert success {state.successes}/{state.attempts})")
            kept = _attempt(state, spec, suite, agent, env, probe_env, seed, filter_demos)
            partial.save(state, new_episode=kept)
            if kept and len(state.episodes) == 1:
                _refuse_a_store_too_big_for_memory(spec, state.episodes, episodes)
            if progress:
                progress(spec.id, len(state.episodes), state.attempts)
    finally:
        env.close()
        if probe_env is not None:
            probe_env.close()
    report.attempts, report.successes, report.first_success_steps = state.attempts, state.successes, state.first_success_steps
    report.kept = len(state.episodes)
    report.steps = int(sum(len(ep[C.ZARR_KEY[C.ACTION]]) for ep in state.episodes))
    report.wall_s = time.perf_counter() - start
    attrs = _store_attrs(spec, suite, seed, state.seeds, report, filter_demos, env)
    attrs["env_protocol"] = env_kwargs.get("protocol", "mbabench")
    if fingerprint is not None:
        attrs["expert_sha256"] = fingerprint
    write_store(path, state.episodes, attrs)
    partial.clear()
    return report


def _attempt(state, spec: TaskSpec, suite, agent, env, probe_env, seed: int, filter_demos: bool) -> bool:
    """One expert attempt, the next of `state` (its seed fixed by the attempt's index): counted, and the episode
    kept in `state` if it passes the demo filter. With a probe env (a state-based expert) the attempt runs
    without cameras first and is recorded only if it passes; the recorded episode then decides."""
    s = episode_seed(seed, spec.id, state.attempts)
    state.attempts += 1
    episode = None
    if probe_env is not None:
        infos, _ = _rollout(probe_env, agent, s, spec.episode_length, record=False)
    else:
        infos, episode = _rollout(env, agent, s, spec.episode_length, record=True)
    flags = [bool(i.get("success", False)) for i in infos]
    if any(flags):
        state.successes += 1
        state.first_success_steps.append(flags.index(True))
    if filter_demos and not suite.keep_demo(infos):
        return False
    if episode is None:
        infos, episode = _rollout(env, agent, s, spec.episode_length, record=True)
    if filter_demos and not suite.keep_demo(infos):
        return False
    state.keep(episode, s)
    return True


def _refuse_a_store_too_big_for_memory(spec: TaskSpec, kept: list[dict[str, np.ndarray]], episodes: int,
                                       memory: int | None = None) -> None:
    """A store is held in memory until it is written at the end, so a count of episodes whose store
    cannot fit in this machine's RAM (a typo in --episodes, most often) would fail only after hours.
    It is refused as soon as one kept episode shows the size; the kept ones stay for a smaller count."""
    from mbabench.memory import physical_memory_bytes

    memory = physical_memory_bytes() if memory is None else memory
    if memory is None or not kept:
        return
    per_episode = sum(a.nbytes for episode in kept for a in episode.values()) / len(kept)
    if per_episode * episodes > memory:
        raise MbabenchError(
            f"{spec.id}: a store of {episodes} episodes needs about {per_episode * episodes / 2**30:.3g} GiB of memory "
            f"({per_episode / 2**20:.1f} MiB per episode, held until the store is written) and this machine has "
            f"{memory / 2**30:.1f} GiB: lower --episodes (the {len(kept)} kept so far are kept for the next run)")


def _store_attrs(spec: TaskSpec, suite, seed: int, kept_seeds: list[int], report: TaskReport, filter_demos: bool, env) -> dict:
    """Everything needed to tell whether two stores are comparable."""
    from mbabench.results import code_version

    obs_space = getattr(env, "observation_space", None)
    num_points = obs_space[C.POINT_CLOUD].shape[0] if obs_space is not None and C.POINT_CLOUD in obs_space.spaces else spec.num_points
    attrs = {
        "task": spec.id,
        "env_id": spec.env_id,
        "suite": spec.suite,
        "suite_version": C.SUITE_VERSION[spec.suite],
        "code_version": code_version(),
        "seed": int(seed),
        "episode_seeds": [int(s) for s in kept_seeds],
        "expert": report.expert or spec.expert,
        "demo_filter": "keep_demo" if filter_demos else "none",
        "object": spec.object,
        "camera": spec.camera,
        "image_size": spec.image_size,
        "depth_size": spec.depth_size,
        "num_points": int(num_points),
        "crop_min": list(spec.crop_min),
        "crop_max": list(spec.crop_max),
        "episode_length": spec.episode_length,
        "packages": package_versions(),
        "expert_stats": {
            "attempts": report.attempts,
            "kept": len(kept_seeds),
            "successes": report.successes,
            "success_rate": report.success_rate,
            "mean_first_success_step": report.mean_first_success,
        },
    }
    if hasattr(suite, "store_attrs"):
        attrs.update(suite.store_attrs(spec))
    return attrs


def _worker(args: tuple) -> TaskReport:
    spec, episodes, seed, out, expert, filter_demos, dexart_expert, resume, queue = args
    put = (lambda *a: queue.put(a)) if queue is not None else None
    return generate_task(spec, episodes, seed, out, expert, filter_demos, progress=put, dexart_expert=dexart_expert,
                         resume=resume)


def generate(tasks: list[TaskSpec], episodes: int | None = None, seed: int = 0, out: Path | str = Path("data"),
             workers: int = 1, expert: Path | str | None = None, filter_demos: bool = True, force: bool = False,
             console=None, dexart_expert: str = "auto"):
    """Generate the demo stores of `tasks`; returns a rich Table summarising what happened.

    `episodes` defaults to each task's registry `num_demos`. Complete stores are skipped unless
    `force`; a complete store made with other settings is an error rather than silently reused.
    `dexart_expert`: auto (PPO where a checkpoint exists, else the scripted expert), ppo or scripted.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    out = Path(out)
    expert = Path(expert) if expert is not None else None
    if episodes is not None and episodes <= 0:
        raise MbabenchError(f"--episodes must be positive, got {episodes}")
    episode_seed(seed, "", 0)  # a bad --seed fails before any env is built
    if workers <= 0:
        raise MbabenchError(f"--workers must be positive, got {workers}")
    if dexart_expert not in DEXART_EXPERTS:
        raise MbabenchError(f"unknown --dexart-expert {dexart_expert!r}; expected one of {', '.join(DEXART_EXPERTS)}")
    reports: dict[str, TaskReport] = {}
    todo: list[tuple[TaskSpec, int]] = []
    for spec in tasks:
        n = episodes or spec.num_demos
        path = store_path(out, spec.id, seed)
        if not force and is_complete(path):
            _check_reusable(path, spec, n, seed, dexart_expert, expert)
            shutil.rmtree(partial_path(path), ignore_errors=True)  # a kill between the store and this cleanup
            reports[spec.id] = TaskReport(task=spec.id, status="skipped")
            continue
        todo.append((spec, n))
    if todo:
        check_writable_dir(out)  # before hours of episodes

    columns = (TextColumn("{task.description:<34}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("attempts {task.fields[attempts]}"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=False) as bar:
        bars = {spec.id: bar.add_task(spec.id, total=n, attempts=0) for spec, n in todo}

        def update(task_id: str, kept: int, attempts: int) -> None:
            bar.update(bars[task_id], completed=kept, attempts=attempts)

        def finished(r: TaskReport) -> None:
            reports[r.task] = r
            bar.console.print(f"{r.task}: kept {r.kept}/{r.attempts} attempts, {r.expert} expert success {100 * r.success_rate:.0f}%, "
                            f"{r.steps} steps in {r.wall_s:.0f} s", highlight=False, soft_wrap=True)

        if workers == 1 or len(todo) <= 1:
            for spec, n in todo:
                finished(generate_task(spec, n, seed, out, expert, filter_demos, progress=update, dexart_expert=dexart_expert,
                                       resume=not force))
        else:
            _run_parallel(todo, seed, out, expert, filter_demos, dexart_expert, not force, workers, update, finished)
    return summary_table(tasks, reports)


def _run_parallel(todo, seed, out, expert, filter_demos, dexart_expert, resume, workers, update, finished) -> None:
    """Tasks in `workers` spawned processes (spawn, not fork: forked EGL/OpenGL contexts break)."""
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            pending = {pool.submit(_worker, (spec, n, seed, out, expert, filter_demos, dexart_expert, resume, q)): spec for spec, n in todo}
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                while True:
                    try:
                        update(*q.get_nowait())
                    except queue_mod.Empty:
                        break
                for fut in done:
                    pending.pop(fut)
                    finished(fut.result())  # re-raises a worker's MbabenchError here


def _check_reusable(path: Path, spec: TaskSpec, episodes: int, seed: int, dexart_expert: str = "auto",
                    expert: Path | None = None) -> None:
    import zarr

    attrs = dict(zarr.open_group(str(path), mode="r").attrs)
    made_by = attrs.get("expert_sha256")
    if made_by is not None:
        try:
            now = _expert_fingerprint(spec, expert, str(attrs.get("expert")))
        except MbabenchError:  # that expert's checkpoint is gone: the store is all there is of it
            now = made_by
        if now != made_by:
            raise MbabenchError(f"{path} was made by another checkpoint of the {attrs.get('expert')} expert (its files "
                                f"have changed since); use --force to regenerate")
    if spec.suite == "dexart" and dexart_expert != "auto":
        asked = DEXART_SCRIPTED if dexart_expert == "scripted" else spec.expert
        if attrs.get("expert") != asked:
            raise MbabenchError(f"{path} exists with demos of expert {attrs.get('expert')!r} but --dexart-expert "
                                f"{dexart_expert} was asked; use --force to regenerate")
    have = (attrs.get("num_episodes"), attrs.get("seed"), attrs.get("suite_version"))
    want = (episodes, seed, C.SUITE_VERSION[spec.suite])
    if have != want:
        raise MbabenchError(
            f"{path} exists with episodes={have[0]}, seed={have[1]}, suite_version={have[2]} but "
            f"episodes={want[0]}, seed={want[1]}, suite_version={want[2]} was asked; use --force to regenerate")


def summary_table(tasks: list[TaskSpec], reports: dict[str, TaskReport]):
    """One row per task: kept/attempts (or 'skipped'), expert success, mean first-success step, steps, wall time."""
    from rich.table import Table

    table = Table(title="demo generation")
    table.add_column("task", overflow="fold", min_width=20)
    # "success": attempts with success on >= 1 step; "1st ok": mean step of the first success.
    for col in ("kept/tries", "success", "1st ok", "steps", "wall s"):
        table.add_column(col, justify="right", no_wrap=True)
    for spec in tasks:
        r = reports[spec.id]
        if r.status == "skipped":
            table.add_row(r.task, "skipped", "", "", "", "")
            continue
        table.add_row(r.task, f"{r.kept}/{r.attempts}", f"{100 * r.success_rate:.0f}%", f"{r.mean_first_success:.0f}",
                      str(r.steps), f"{r.wall_s:.1f}")
    return table
