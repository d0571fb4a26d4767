"""Demo stores as LeRobotDatasets: export, read back frame by frame (our reader and, where installed,
LeRobot's own), import for the policies that can train on it, and refusals in one line."""

import json
import sys

import numpy as np
import pytest

from mbabench.demos import lerobot as L
from mbabench.demos.store import DemoStore, store_path, write_store
from mbabench.errors import MbabenchError
from mbabench.rotations import pose7_to_pose9
from mbabench.tasks import get_task

TASK = "metaworld/drawer-open"


def smooth_store(data, task_id=TASK, episodes=2, length=12, drop=()):
    """A store with the task's shapes; images are smooth gradients (H.264 keeps them close, not noise)."""
    spec = get_task(task_id)
    rng = np.random.default_rng(1)
    s = spec.image_size
    yy, xx = np.mgrid[0:s, 0:s]
    eps = []
    for e in range(episodes):
        img = np.stack([np.stack([(xx * 2 + 40 * t) % 256, (yy * 2 + 5 * e) % 256, (xx + yy) % 256], -1)
                        for t in range(length)]).astype(np.uint8)
        quat = rng.standard_normal((length, 4))
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        ep = {"point_cloud": rng.uniform(-1, 1, (length, spec.num_points, 6)).astype(np.float32), "img": img,
              "depth": rng.uniform(0, 2, (length, 8, 8)).astype(np.float32),
              "state": rng.standard_normal((length, spec.agent_pos_dim)).astype(np.float32),
              "action": rng.uniform(-1, 1, (length, spec.action_dim)).astype(np.float32),
              "object_pose": np.concatenate([rng.standard_normal((length, 3)), quat], 1).astype(np.float32)}
        eps.append({k: v for k, v in ep.items() if k not in drop})
    return write_store(store_path(data, task_id), eps, {"task": task_id, "synthetic": True})


def test_export_reads_back_every_frame(tmp_path):
    src = smooth_store(tmp_path / "data", length=12)
    out = L.export_store(src, tmp_path / "lerobot" / TASK, TASK, fps=10)
    info, episodes, tasks = L.read_dataset(out)
    store = DemoStore(src)
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 2 and info["total_frames"] == 24
    assert tasks == [TASK] and len(episodes) == store.num_episodes
    assert info["features"]["observation.image"]["dtype"] == "video"
    assert info["features"]["observation.point_cloud"]["shape"] == [get_task(TASK).num_points, 6]
    for i, ep in enumerate(episodes):
        z = store.episode(i)
        for feature, key in [("action", "action"), ("observation.state", "state"), ("observation.object_pose", "object_pose"),
                             ("observation.point_cloud", "point_cloud"), ("observation.depth", "depth")]:
            assert np.array_equal(ep[feature], z[key]), feature
        nxt = np.minimum(np.arange(12) + 1, 11)
        assert np.allclose(ep["object_motion"], pose7_to_pose9(z["object_pose"][nxt]), atol=1e-6)
        assert len(ep["observation.image"]) == 12  # the video has one frame per step
        assert np.abs(ep["observation.image"].astype(int) - z["img"]).mean() < 3  # H.264 at crf 10
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert np.allclose(stats["action"]["mean"], store.arrays["action"].mean(0), atol=1e-6)


def test_lerobots_own_reader_reads_the_export(tmp_path):
    pytest.importorskip("ledataset")
    pytest.importorskip("av")
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from lerobot_reader import lerobot_dataset

    src = smooth_store(tmp_path / "data", length=10)
    out = L.export_store(src, tmp_path / "lerobot" / TASK, TASK, fps=10)
    ds = lerobot_dataset(out)
    store = DemoStore(src)
    assert (ds.num_episodes, ds.num_frames, ds.fps) == (2, 20, 10)
    for i in range(ds.num_frames):
        item = ds[i]
        z = store.arrays
        assert np.array_equal(item["action"].numpy(), z["action"][i])
        assert np.array_equal(item["observation.state"].numpy(), z["state"][i])
        assert np.array_equal(item["observation.object_pose"].numpy(), z["object_pose"][i])
        assert item["task"] == TASK
        frame = (item["observation.image"].permute(1, 2, 0).numpy() * 255).round()
        assert np.abs(frame - z["img"][i]).mean() < 3  # the frame of this step, not a neighbour's


def test_import_gives_back_the_store(tmp_path):
    src = smooth_store(tmp_path / "data")
    out = L.export_store(src, tmp_path / "lerobot" / TASK, TASK)
    imported = L.import_dataset(out, TASK, tmp_path / "imported", ["dp3_mba", "dp"])
    a, b = DemoStore(src), DemoStore(imported)
    assert np.array_equal(a.episode_ends, b.episode_ends)
    for key in ("action", "state", "object_pose", "point_cloud", "depth"):
        assert np.array_equal(a.arrays[key], b.arrays[key]), key
    assert b.arrays["img"].dtype == np.uint8 and b.arrays["img"].shape == a.arrays["img"].shape
    assert b.attrs["imported_from"] == "LeRobotDataset v3.0" and b.attrs["task"] == TASK


@pytest.mark.parametrize("drop, policy, feature", [
    (("object_pose",), "dp3_mba", "observation.object_pose"),
    (("point_cloud",), "dp3", "observation.point_cloud"),
    (("img",), "dp_mba", "observation.image"),
])
def test_import_refuses_a_dataset_without_what_the_policy_needs(tmp_path, drop, policy, feature):
    src = smooth_store(tmp_path / "data", drop=drop)
    out = L.export_store(src, tmp_path / "lerobot" / TASK, TASK)
    with pytest.raises(MbabenchError, match=f"has no feature {feature}, which {policy} needs") as e:
        L.import_dataset(out, TASK, tmp_path / "imported", [policy])
    assert "\n" not in str(e.value)
    assert not (tmp_path / "imported").exists()


def test_a_store_without_point_clouds_still_serves_dp(tmp_path):
    src = smooth_store(tmp_path / "data", drop=("point_cloud",))
    imported = L.import_dataset(L.export_store(src, tmp_path / "lr", TASK), TASK, tmp_path / "imported", ["dp"])
    assert "point_cloud" not in DemoStore(imported).available


def test_import_refuses_other_layouts_and_shapes(tmp_path):
    with pytest.raises(MbabenchError, match="not a LeRobotDataset"):
        L.import_dataset(tmp_path, TASK, tmp_path / "imported", ["dp3"])
    out = L.export_store(smooth_store(tmp_path / "data"), tmp_path / "lr", TASK)
    with pytest.raises(MbabenchError, match="holds demos of metaworld/drawer-open, not adroit/door"):
        L.import_dataset(out, "adroit/door", tmp_path / "imported", ["dp3"])  # an export keeps its task
    info = json.loads((out / "meta" / "info.json").read_text())
    (out / "meta" / "info.json").write_text(json.dumps(info | {"mbabench": {}}))  # a dataset of another origin
    with pytest.raises(MbabenchError, match=r"action has shape \(4,\), adroit/door needs \(28,\)"):
        L.import_dataset(out, "adroit/door", tmp_path / "imported", ["dp3"])
    (out / "meta" / "info.json").write_text(json.dumps(info | {"codebase_version": "v2.1"}))
    with pytest.raises(MbabenchError, match="LeRobotDataset v2.1; this reader reads v3.x"):
        L.import_dataset(out, TASK, tmp_path / "imported", ["dp3"])


@pytest.mark.parametrize("damage", ["feature-not-a-mapping", "shape", "no-shape", "no-fps", "fps-text", "no-video-path",
                                    "section-a-list"])
def test_a_damaged_dataset_is_refused_in_one_line(tmp_path, damage):
    out = L.export_store(smooth_store(tmp_path / "data"), tmp_path / "lr", TASK)
    path = out / "meta" / "info.json"
    info = json.loads(path.read_text())
    features = info["features"]
    if damage == "feature-not-a-mapping":
        features["action"] = 5
    elif damage == "shape":
        features["action"]["shape"] = [7]
    elif damage == "no-shape":
        del features["action"]["shape"]
    elif damage == "no-fps":
        del info["fps"]
    elif damage == "fps-text":
        info["fps"] = "ten"
    elif damage == "no-video-path":
        del info["video_path"]
    else:
        info["mbabench"] = [1, 2]
    path.write_text(json.dumps(info))
    with pytest.raises(MbabenchError) as e:
        L.import_dataset(out, TASK, tmp_path / "imported", ["dp3", "dp"])
    assert "\n" not in str(e.value) and str(out) in str(e.value)
    assert not (tmp_path / "imported").exists()


def test_an_export_that_fails_leaves_nothing_half_written(tmp_path, monkeypatch):
    src = smooth_store(tmp_path / "data")
    monkeypatch.setattr(L, "_write_video", lambda *a: (_ for _ in ()).throw(RuntimeError("disk full")))
    with pytest.raises(RuntimeError):
        L.export_store(src, tmp_path / "lr", TASK)
    assert not (tmp_path / "lr").exists() and [p.name for p in tmp_path.iterdir()] == ["data"]


def _cli(monkeypatch, *args):
    from mbabench import cli

    monkeypatch.setattr(sys, "argv", ["mbabench", *args])
    try:
        cli.main()
    except SystemExit as e:
        return e.code
    return 0


def test_the_cli_exports_then_refuses_an_import_that_lacks_a_feature(tmp_path, monkeypatch, capsys):
    smooth_store(tmp_path / "data", drop=("object_pose",))
    assert _cli(monkeypatch, "export-demos", "--format", "lerobot", "--tasks", TASK, "--demos", str(tmp_path / "data"),
                "--out", str(tmp_path / "lr")) == 0
    assert (tmp_path / "lr" / TASK / "meta" / "info.json").is_file()
    assert _cli(monkeypatch, "export-demos", "--tasks", TASK, "--demos", str(tmp_path / "data"),
                "--out", str(tmp_path / "lr")) == 2
    assert "exists: pass --force" in capsys.readouterr().err
    code = _cli(monkeypatch, "import-demos", "--format", "lerobot", "--from", str(tmp_path / "lr" / TASK),
                "--task", TASK, "--out", str(tmp_path / "imported"))
    err = capsys.readouterr().err.strip()
    assert code == 2 and "has no feature observation.object_pose, which dp_mba, dp3_mba needs" in err
    assert len(err.splitlines()) == 1 and not (tmp_path / "imported").exists()
    assert _cli(monkeypatch, "import-demos", "--from", str(tmp_path / "lr" / TASK), "--task", TASK,
                "--policies", "dp,dp3", "--out", str(tmp_path / "imported")) == 0
    assert DemoStore(store_path(tmp_path / "imported", TASK)).num_episodes == 2
    assert _cli(monkeypatch, "import-demos", "--format", "rlds", "--from", str(tmp_path), "--task", TASK) == 2
    assert "unknown --format 'rlds'" in capsys.readouterr().err
