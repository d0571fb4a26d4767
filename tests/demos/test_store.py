"""Store integrity: a damaged store is refused, naming the array; stores without a record still open."""

import subprocess
import sys

import numpy as np
import pytest

from mbabench.demos.store import INTEGRITY_ATTR, DemoStore, store_path, write_store
from mbabench.errors import MbabenchError


def _episodes(n=2, length=150):
    rng = np.random.default_rng(0)
    return [{"point_cloud": rng.standard_normal((length, 8, 6)).astype(np.float32),
             "state": rng.standard_normal((length, 9)).astype(np.float32),
             "action": rng.uniform(-1, 1, (length, 4)).astype(np.float32)} for _ in range(n)]


def _chunk_files(path, key):
    return sorted(p for p in (path / "data" / key).rglob("*") if p.is_file() and p.name != "zarr.json")


def test_every_chunk_is_written_and_recorded_even_all_zero_ones(tmp_path):
    eps = _episodes()
    for ep in eps:
        ep["action"][:] = 0.0  # zarr 3 skips all-fill chunks unless told otherwise
    path = write_store(tmp_path / "s.zarr", eps, {})
    assert len(_chunk_files(path, "action")) == 3  # 300 steps in chunks of 100
    record = DemoStore(path).attrs[INTEGRITY_ATTR]
    assert record["data/action"]["chunks"] == 3 and set(record) == {"data/action", "data/point_cloud", "data/state",
                                                                     "meta/episode_ends"}


def test_a_deleted_chunk_is_refused_naming_the_array(tmp_path):
    path = write_store(tmp_path / "s.zarr", _episodes(), {})
    _chunk_files(path, "action")[1].unlink()
    with pytest.raises(MbabenchError, match=r"data/action is damaged: 2 of its 3 chunk files are present") as err:
        DemoStore(path)
    # the message names the command that replaces it (generate-demos skips a complete store without --force)
    assert "generate-demos --tasks" in str(err.value) and "--force" in str(err.value)
    DemoStore(path, keys=("state",))  # the arrays a reader does not load are not its concern


def test_changed_contents_fail_the_checksum(tmp_path):
    import zarr

    path = write_store(tmp_path / "s.zarr", _episodes(), {})
    arr = zarr.open_group(str(path), mode="r+")["data"]["state"]
    arr[5] = 0.0  # same chunk files, other bytes
    with pytest.raises(MbabenchError, match="data/state does not match the checksum"):
        DemoStore(path)


def test_a_store_without_a_record_opens_with_a_one_line_notice(tmp_path, capsys):
    import zarr

    path = write_store(tmp_path / "s.zarr", _episodes(), {})
    root = zarr.open_group(str(path), mode="r+")
    del root.attrs[INTEGRITY_ATTR]  # as DP3's own scripts write it
    store = DemoStore(path)
    assert store.num_steps == 300
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("notice:") and "no integrity record" in err[0]


def test_train_cli_refuses_a_store_with_a_deleted_action_chunk(tmp_path):
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "sweep"))
    from synthetic_demos import write_store_like

    path = write_store_like(tmp_path / "data", "metaworld/drawer-open", episodes=3, length=80)
    _chunk_files(path, "action")[0].unlink()
    r = subprocess.run([sys.executable, "-m", "mbabench", "train", "--task", "metaworld/drawer-open", "--policy", "dp3",
                        "--profile", "smoke", "--demos", str(tmp_path / "data"), "--out", str(tmp_path / "runs"),
                        "--no-progress", "--device", "cpu"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "data/action is damaged" in lines[0], r.stderr
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").rglob("*.json"))
    assert path == store_path(tmp_path / "data", "metaworld/drawer-open")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_store_with_non_finite_values_is_refused_naming_the_array_and_episode(tmp_path, value):
    episodes = _episodes(3, length=10)
    episodes[2]["state"][4, 1] = value
    path = write_store(store_path(tmp_path, "metaworld/reach"), episodes, {"task": "metaworld/reach"})
    with pytest.raises(MbabenchError, match=r"data/state holds NaN or inf values \(1 step\(s\), the first in episode 2 "
                                            r"at its step 4\)"):
        DemoStore(path)
    assert DemoStore(path, keys=("action",)).num_episodes == 3  # only the arrays a reader loads are checked
