"""Demo generation: stores the reader loads, determinism, skipping, the attempt cap, clean errors."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("metaworld")

from mbabench import constants as C  # noqa: E402
from mbabench.demos import generate as gen  # noqa: E402
from mbabench.demos.dataset import DemoDataset  # noqa: E402
from mbabench.demos.store import DemoStore, store_path  # noqa: E402
from mbabench.errors import MbabenchError  # noqa: E402
from mbabench.tasks import get_task  # noqa: E402


def short(task_id: str, steps: int = 30):
    """A registry task with a short episode, so that unfiltered generation tests stay fast."""
    return dataclasses.replace(get_task(task_id), episode_length=steps)


@pytest.fixture(scope="module")
def two_task_store(tmp_path_factory):
    """The real thing at the smallest scale: 200-step expert demos, DP3's filter on, two tasks."""
    out = tmp_path_factory.mktemp("demos")
    tasks = [get_task("metaworld/reach"), get_task("metaworld/drawer-open")]
    table = gen.generate(tasks, episodes=1, seed=0, out=out)
    return out, tasks, table


def test_generated_store_has_dp3_layout_and_loads_as_windows(two_task_store):
    out, tasks, table = two_task_store
    assert table.row_count == 2
    for spec in tasks:
        store = DemoStore(store_path(out, spec.id))
        a = store.arrays
        T = store.num_steps
        assert T == spec.episode_length  # DP3 records the whole 200-step episode
        assert a["point_cloud"].shape == (T, spec.num_points, 6) and a["point_cloud"].dtype == np.float32
        assert a["img"].shape == (T, spec.image_size, spec.image_size, 3) and a["img"].dtype == np.uint8
        assert a["depth"].shape == (T, spec.depth_size, spec.depth_size)
        assert a["state"].shape == (T, 9) and a["full_state"].shape == (T, 39) and a["action"].shape == (T, 4)
        assert a["object_pose"].shape == (T, 7)
        np.testing.assert_allclose(np.linalg.norm(a["object_pose"][:, 3:], axis=1), 1.0, atol=1e-5)
        stats = store.attrs["expert_stats"]
        assert stats["kept"] == 1 and stats["attempts"] >= 1
        assert store.attrs["seed"] == 0 and len(store.attrs["episode_seeds"]) == 1
        assert store.attrs["packages"]["metaworld"] == "3.1.1"
        ds = DemoDataset(store_path(out, spec.id), obs_keys=(C.POINT_CLOUD, C.AGENT_POS, C.IMAGE), split="all",
                         with_object_motion=True)
        item = ds[0]
        assert item[C.ACTION].shape == (16, 4) and item[C.OBJECT_MOTION].shape == (16, 9)
    # The recorded drawer actually opens over the demo.
    pose = DemoStore(store_path(out, "metaworld/drawer-open")).arrays["object_pose"]
    assert np.linalg.norm(pose[-1, :3] - pose[0, :3]) > 0.1


def test_complete_stores_are_skipped_and_mismatches_refused(two_task_store):
    out, tasks, _ = two_task_store
    path = store_path(out, tasks[0].id)
    before = (path / "zarr.json").stat().st_mtime_ns
    gen.generate(tasks[:1], episodes=1, seed=0, out=out)
    assert (path / "zarr.json").stat().st_mtime_ns == before
    with pytest.raises(MbabenchError, match="--force"):
        gen.generate(tasks[:1], episodes=2, seed=0, out=out)


def test_same_seed_gives_identical_arrays_and_another_seed_differs(tmp_path):
    tasks = [short("metaworld/pick-place")]
    for name, seed in (("a", 4), ("b", 4), ("c", 5)):
        gen.generate(tasks, episodes=2, seed=seed, out=tmp_path / name, filter_demos=False)
    a, b, c = (DemoStore(store_path(tmp_path / n, tasks[0].id, seed)) for n, seed in (("a", 4), ("b", 4), ("c", 5)))
    assert store_path(tmp_path / "c", tasks[0].id, 5).name == "pick-place.demo5.zarr"  # a demo set per seed
    assert a.arrays.keys() == b.arrays.keys()
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k]), k
    assert a.attrs["episode_seeds"] == b.attrs["episode_seeds"] != c.attrs["episode_seeds"]
    assert not np.array_equal(a.arrays["object_pose"], c.arrays["object_pose"])


def test_another_episode_count_continues_a_stopped_generation_and_a_typo_is_refused_early(tmp_path, monkeypatch):
    task, out = short("metaworld/pick-place"), tmp_path / "resumed"
    with pytest.raises(MbabenchError, match=r"a store of 1000000000000 episodes needs about .* lower --episodes"):
        gen.generate([task], episodes=10**12, out=out, filter_demos=False)  # refused after its first episode

    def stopped_at_the_write(*args):
        raise RuntimeError("stopped before the store was written")

    monkeypatch.setattr(gen, "write_store", stopped_at_the_write)
    with pytest.raises(RuntimeError):
        gen.generate([task], episodes=3, out=out, filter_demos=False)
    monkeypatch.undo()
    gen.generate([task], episodes=2, out=out, filter_demos=False)  # fewer than kept: cut back to the 2nd
    gen.generate([task], episodes=2, out=tmp_path / "clean", filter_demos=False)

    resumed, clean = (DemoStore(store_path(tmp_path / name, task.id)) for name in ("resumed", "clean"))
    assert resumed.attrs == clean.attrs  # seeds and expert statistics: the three runs were one generation
    for k in clean.arrays:
        assert np.array_equal(resumed.arrays[k], clean.arrays[k]), k


def test_episode_seeds_depend_on_seed_task_and_attempt_only():
    s = gen.episode_seed(0, "metaworld/reach", 0)
    assert s == gen.episode_seed(0, "metaworld/reach", 0)
    assert len({s, gen.episode_seed(1, "metaworld/reach", 0), gen.episode_seed(0, "metaworld/push", 0),
                gen.episode_seed(0, "metaworld/reach", 1)}) == 4


def test_attempt_cap_gives_a_clear_error(tmp_path, monkeypatch):
    class Idle:
        def reset(self):
            pass

        def act(self, obs):
            return np.zeros(4, dtype=np.float32)

    monkeypatch.setattr("mbabench.experts.load_expert", lambda spec, checkpoint=None: Idle())
    monkeypatch.setattr(gen, "MAX_ATTEMPTS_PER_DEMO", 2)
    with pytest.raises(MbabenchError, match="passed the demo filter in 2 attempts"):
        gen.generate([short("metaworld/drawer-open", 5)], episodes=1, out=tmp_path)
    assert not store_path(tmp_path, "metaworld/drawer-open").exists()


def test_corrupt_store_is_a_clean_error(tmp_path):
    tasks = [short("metaworld/reach", 10)]
    gen.generate(tasks, episodes=1, out=tmp_path, filter_demos=False)
    path = store_path(tmp_path, tasks[0].id)
    chunk = next(p for p in (path / "data" / "point_cloud").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunk.write_bytes(b"not a blosc chunk")
    with pytest.raises(MbabenchError, match="corrupt|unreadable"):
        DemoStore(path)
    (path / "meta" / "episode_ends" / "zarr.json").write_text("{")
    with pytest.raises(MbabenchError):
        DemoStore(path)


def test_cli_unknown_task_is_one_line_exit_2():
    r = subprocess.run([sys.executable, "-m", "mbabench", "generate-demos", "--tasks", "nope"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "unknown task 'nope'" in r.stderr
