"""The episodes a generation kept so far: read back exactly, never mixed with other settings, never
trusted when damaged, never unpickled."""

import numpy as np
import pytest

from mbabench.demos.partial import PROGRESS, PartialStore, Progress, partial_path

SETTINGS = {"task": "metaworld/reach", "seed": 0, "episodes": 3}


def _episode(rng, length=4):
    return {"action": rng.standard_normal((length, 4)).astype(np.float32),
            "img": rng.integers(0, 255, (length, 8, 8, 3), dtype=np.uint8)}


def _saved(store, rng) -> Progress:
    partial, progress = PartialStore(store, SETTINGS), Progress()
    for seed in (11, 12):
        progress.attempts += 2
        partial.save(progress, new_episode=False)  # an attempt the filter dropped
        progress.successes += 1
        progress.first_success_steps.append(seed)
        progress.keep(_episode(rng), seed)
        partial.save(progress, new_episode=True)
    return progress


def test_a_resume_reads_back_what_was_saved(tmp_path):
    store = tmp_path / "metaworld" / "reach.zarr"
    saved = _saved(store, np.random.default_rng(0))
    back = PartialStore(store, SETTINGS).resume()
    assert (back.attempts, back.successes, back.first_success_steps, back.seeds) == (4, 2, [11, 12], [11, 12])
    for a, b in zip(back.episodes, saved.episodes):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) and a[k].dtype == b[k].dtype for k in a)


def test_other_settings_start_over(tmp_path, capsys):
    store = tmp_path / "reach.zarr"
    _saved(store, np.random.default_rng(0))
    back = PartialStore(store, {**SETTINGS, "seed": 1}).resume()
    assert back == Progress() and not partial_path(store).exists()
    assert "made with other settings" in capsys.readouterr().err


def test_another_episode_count_continues_the_same_generation(tmp_path, capsys):
    store = tmp_path / "reach.zarr"
    saved = _saved(store, np.random.default_rng(0))
    back = PartialStore(store, {**SETTINGS, "episodes": 10}).resume()
    assert (back.attempts, back.seeds, len(back.episodes)) == (saved.attempts, saved.seeds, 2)
    assert "other settings" not in capsys.readouterr().err
    assert back.cut_to(1)  # where a generation asked for one episode stopped
    assert (back.attempts, back.successes, back.first_success_steps, back.seeds, len(back.episodes)) == (2, 1, [11], [11], 1)


def test_a_folder_without_marks_cannot_be_cut_back(tmp_path):
    import json

    store = tmp_path / "reach.zarr"
    _saved(store, np.random.default_rng(0))
    progress = partial_path(store) / PROGRESS
    raw = json.loads(progress.read_text())
    for kept in raw["kept"]:
        del kept["mark"]  # as written before marks were recorded
    progress.write_text(json.dumps(raw))
    back = PartialStore(store, SETTINGS).resume()
    assert len(back.episodes) == 2 and back.marks is None and not back.cut_to(1)


@pytest.mark.parametrize("damage", ["bytes", "pickle", "progress"])
def test_a_damaged_or_pickled_episode_starts_over(tmp_path, capsys, damage):
    store = tmp_path / "reach.zarr"
    _saved(store, np.random.default_rng(0))
    episode = partial_path(store) / "episode_000001.npz"
    marker = tmp_path / "payload-ran"
    if damage == "bytes":
        episode.write_bytes(episode.read_bytes()[:100])
    elif damage == "pickle":
        from payloads import Payload

        with open(episode, "wb") as f:
            np.savez(f, action=np.array([Payload(marker)], dtype=object))
    else:
        (partial_path(store) / PROGRESS).write_text("{")
    assert PartialStore(store, SETTINGS).resume() == Progress()
    assert "starting this task over" in capsys.readouterr().err
    assert not marker.exists()
