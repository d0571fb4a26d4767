"""The Ray driver's side (`run_ray`): what it asks the cluster for, and what it records when tasks die.

A real local Ray instance cannot show either: it has no GPUs and its tasks do not die on demand. A
stand-in for the `ray` module (just the calls `run_ray` makes) runs each task's real body,
`run_attempt` with the fake trainer in a real worker process, when the driver waits for it.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time

import fake_trainer
import pytest
from rich.console import Console

from mbabench.errors import MbabenchError
from mbabench.sweep import state as S
from mbabench.sweep.plan import make_plan
from mbabench.sweep.ray_executor import run_ray

QUIET = Console(file=open(os.devnull, "w"))


class FakeRay:
    """`ray` as `run_ray` uses it: one task at a time, run in this process when `get` asks for it.
    `behaviour(fn, job_json, token, gpu)` replaces a task's body (default: the body itself)."""

    def __init__(self, gpus: float = 0.0, behaviour=None):
        self.resources = {"CPU": 4.0, "GPU": float(gpus)}
        self.behaviour = behaviour or (lambda fn, *args: fn(*args))
        self.initialized, self.init_kwargs, self.options = False, None, None
        self.submitted: list = []  # (job, token, gpu) of every task, in order
        self.cancelled: list = []

    def is_initialized(self):
        return self.initialized

    def init(self, **kwargs):
        self.init_kwargs, self.initialized = kwargs, True

    def cluster_resources(self):
        return dict(self.resources)

    def remote(self, **options):
        self.options = options
        fake = self

        def wrap(fn):
            class Task:
                @staticmethod
                def remote(*args):
                    fake.submitted.append(args)
                    ref = lambda: fake.behaviour(fn, *args)  # noqa: E731  the object ref: calling it "runs" the task
                    ref.ready_at = time.monotonic() + fake.task_seconds(args)
                    return ref

            return Task

        return wrap

    task_seconds = staticmethod(lambda args: 0.0)  # how long a task takes before `wait` reports it ready

    def wait(self, refs, num_returns=1, timeout=None):
        """Ray's contract: up to `num_returns` ready refs, waiting at most `timeout` seconds for one."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            ready = [r for r in refs if r.ready_at <= time.monotonic()][:num_returns]
            if ready or (deadline is not None and time.monotonic() >= deadline):
                return ready, [r for r in refs if r not in ready]
            time.sleep(0.01)

    def get(self, ref):
        return ref()

    def cancel(self, ref, force=False):
        self.cancelled.append(ref)


@pytest.fixture
def workers_import_the_fake_trainer(monkeypatch):
    fake_trainer.importable_in_workers(monkeypatch)


def _install(monkeypatch, fake: FakeRay) -> FakeRay:
    monkeypatch.setitem(sys.modules, "ray", fake)
    return fake


def _plan(tmp_path, seeds="0"):
    return make_plan(tasks="metaworld/reach", policies="dp3", seeds=seeds, out=tmp_path / "results")


@pytest.mark.parametrize("cluster_gpus, device, gpus_per_run, asked, seen", [
    (2, "auto", None, 1.0, "0,1"),  # a GPU cluster: one GPU per run
    (0, "auto", None, 0.0, ""),  # a CPU cluster
    (2, "cpu", None, 0.0, ""),  # --device cpu on a GPU cluster: no GPU asked for, none visible to the run
    (2, "auto", 0.5, 0.5, "0,1"),  # --gpus-per-run 0.5 packs two runs per GPU
])
def test_each_run_asks_for_the_gpus_the_cluster_and_the_device_call_for(
        tmp_path, monkeypatch, workers_import_the_fake_trainer, cluster_gpus, device, gpus_per_run, asked, seen):
    fake = _install(monkeypatch, FakeRay(gpus=cluster_gpus))
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")  # what Ray shows a task, whatever it asked for
    monkeypatch.setenv("MUJOCO_GL", "egl")
    plan = _plan(tmp_path)
    outcome = run_ray(plan, demos=tmp_path / "data", retries=0, device=device, gpus_per_run=gpus_per_run,
                      cpus_per_run=2, trainer=fake_trainer.TRAINER, console=QUIET)
    assert outcome.ok and outcome.ran == list(plan.runs)
    assert fake.options == {"num_cpus": 2, "num_gpus": asked, "max_retries": 0}  # Ray never retries: run_ray does
    assert fake.init_kwargs["runtime_env"]["env_vars"]["MUJOCO_GL"] == "egl"  # the driver's rendering settings
    env = json.loads((plan.folder(plan.runs[0]) / "fake_env.json").read_text())
    assert env["CUDA_VISIBLE_DEVICES"] == seen


@pytest.fixture
def short_leases(monkeypatch):
    """Heartbeats every 0.2 s, stale after 1 s: a dead attempt is known for dead within 1.2 s (long
    enough that a loaded machine's stall between claim and report does not make it stale early)."""
    monkeypatch.setattr(S, "HEARTBEAT_S", 0.2)
    monkeypatch.setattr(S, "STALE_AFTER_S", 1.0)


@pytest.fixture
def trainers():
    """Stand-in trainers that keep heart-beating a run after its Ray task died; stopped after the test."""
    stop, threads = threading.Event(), []

    def start(folder, attempt):
        def beat():
            while not stop.wait(0.05):
                S.heartbeat(folder, attempt)

        threads.append(threading.Thread(target=beat, daemon=True))
        threads[-1].start()

    yield start
    stop.set()
    for t in threads:
        t.join()


def _claims_on_node_b_then_dies(tmp_path, submitted_at, keep_beating=None, seed=0):
    """A task body that claims its run as a real one does (from another node), optionally leaves a
    "trainer" heart-beating it (`keep_beating`: the `trainers` fixture), then dies."""

    def body(fn, job_json, token, gpu):
        submitted_at.append(time.monotonic())
        plan = _plan(tmp_path, seeds=str(seed))
        folder = plan.folder(plan.runs[0])
        with S.claim_lock(folder):
            attempt = S.mark_running(folder, 4242, host="node-b", token=token)
        if keep_beating is not None:
            keep_beating(folder, attempt)
        raise RuntimeError("the node went away")

    return body


def test_a_task_that_dies_is_released_retried_and_finally_failed(tmp_path, monkeypatch, short_leases):
    """A node lost or a worker killed for memory: the task never records its own end. Once its trainer
    has stopped heart-beating, the driver marks the attempt failed, submits it again while retries
    last, then reports it; never sooner, or a trainer still running would get a twin."""
    submitted_at = []
    fake = _install(monkeypatch, FakeRay(behaviour=_claims_on_node_b_then_dies(tmp_path, submitted_at)))
    plan = _plan(tmp_path)
    outcome = run_ray(plan, demos=tmp_path / "data", retries=1, console=QUIET)
    assert outcome.failed == {plan.runs[0]: "ray task died: RuntimeError"}
    assert len(fake.submitted) == 2 and fake.submitted[0][1] != fake.submitted[1][1]  # a fresh token per attempt
    assert submitted_at[1] - submitted_at[0] >= S.STALE_AFTER_S  # retried only once the first was stale
    st = S.read_state(plan.folder(plan.runs[0]))
    assert (st.status, st.attempts, st.error) == ("failed", 2, "ray task died: RuntimeError")


def test_a_dead_task_whose_trainer_still_heartbeats_is_left_running(tmp_path, monkeypatch, short_leases, trainers):
    """Ray lost the node, the shared storage did not: the trainer keeps going. The run is reported busy
    (rerun the sweep later), not retried beside it."""
    submitted_at = []
    fake = _install(monkeypatch, FakeRay(behaviour=_claims_on_node_b_then_dies(tmp_path, submitted_at, keep_beating=trainers)))
    plan = _plan(tmp_path)
    outcome = run_ray(plan, demos=tmp_path / "data", retries=1, console=QUIET)
    assert outcome.busy == list(plan.runs) and not outcome.failed and len(fake.submitted) == 1
    st = S.read_state(plan.folder(plan.runs[0]))
    assert (st.status, st.host, st.token) == ("running", "node-b", fake.submitted[0][1])


def test_other_runs_go_on_while_a_dead_tasks_trainer_is_watched(tmp_path, monkeypatch, short_leases):
    """One run's task dies (its trainer looked alive a moment ago), another's is still running: the
    driver keeps collecting results, looks at the dead one again on time, and retries it then."""
    import fake_trainer

    fake_trainer.importable_in_workers(monkeypatch)
    dies = _claims_on_node_b_then_dies(tmp_path, [], seed=0)
    first = []

    def behaviour(fn, job_json, token, gpu):
        if json.loads(job_json)["seed"] == 0 and not first:
            first.append(token)
            return dies(fn, job_json, token, gpu)
        return fn(job_json, token, gpu)

    fake = _install(monkeypatch, FakeRay(behaviour=behaviour))
    fake.task_seconds = lambda args: 2.0 if json.loads(args[0])["seed"] == 1 else 0.0  # seed 1 takes 2 s
    plan = _plan(tmp_path, seeds="0,1")
    outcome = run_ray(plan, demos=tmp_path / "data", retries=1, trainer=fake_trainer.TRAINER, console=QUIET)
    assert outcome.ok and sorted(k.seed for k in outcome.ran) == [0, 1]
    assert [json.loads(a[0])["seed"] for a in fake.submitted] == [0, 1, 0]  # seed 0 retried once stale
    assert S.read_state(plan.folder(plan.runs[0])).attempts == 2


def test_a_task_that_dies_once_is_run_again(tmp_path, monkeypatch, workers_import_the_fake_trainer):
    deaths = []

    def dies_first(fn, *args):
        if not deaths:
            deaths.append(1)
            raise RuntimeError("worker OOM-killed")
        return fn(*args)

    _install(monkeypatch, FakeRay(behaviour=dies_first))
    plan = _plan(tmp_path)
    outcome = run_ray(plan, demos=tmp_path / "data", retries=1, trainer=fake_trainer.TRAINER, console=QUIET)
    assert outcome.ok and outcome.ran == list(plan.runs)
    assert S.read_state(plan.folder(plan.runs[0])).status == "done"


def test_done_runs_stay_home_and_a_run_another_sweep_owns_is_left_to_it(tmp_path, monkeypatch,
                                                                        workers_import_the_fake_trainer):
    fake = _install(monkeypatch, FakeRay())
    plan = _plan(tmp_path, seeds="0,1,2")
    done, theirs, todo = plan.runs
    fake_trainer.train_run(done.task, done.policy, done.seed, done.profile, out=plan.out)
    S.mark_running(plan.folder(theirs), 7, host="node-b", token="theirs")  # alive: a fresh heartbeat
    outcome = run_ray(plan, demos=tmp_path / "data", retries=1, trainer=fake_trainer.TRAINER, console=QUIET)
    assert (outcome.done, outcome.ran, outcome.busy) == ([done], [todo], [theirs])
    assert len(fake.submitted) == 2  # the finished run is never sent to the cluster
    st = S.read_state(plan.folder(theirs))
    assert (st.status, st.host, st.token) == ("running", "node-b", "theirs")  # untouched


def test_stopping_the_driver_cancels_the_tasks_in_flight(tmp_path, monkeypatch):
    fake = _install(monkeypatch, FakeRay())

    def interrupted(refs, num_returns=1, timeout=None):
        raise KeyboardInterrupt

    fake.wait = interrupted
    with pytest.raises(KeyboardInterrupt):
        run_ray(_plan(tmp_path, seeds="0,1"), demos=tmp_path / "data", console=QUIET)
    assert len(fake.cancelled) == 2


def test_an_unreachable_cluster_is_a_one_line_error(tmp_path, monkeypatch):
    fake = _install(monkeypatch, FakeRay())

    def refuses(**kwargs):
        raise ConnectionError("Could not connect to the GCS at 10.0.0.5:6379\n(a long traceback follows)")

    fake.init = refuses
    with pytest.raises(MbabenchError, match=r"^cannot start or reach the Ray cluster at 'ray://head:10001': "
                                            r"Could not connect to the GCS at 10\.0\.0\.5:6379$"):
        run_ray(_plan(tmp_path), demos=tmp_path / "data", address="ray://head:10001", console=QUIET)
