"""`train --no-resume` keeps the run it discards until the new run's first checkpoint: a new run that
fails before it (a setting that passes every check and still cannot train, a Ctrl-C, a kill) gives the
old run back, byte for byte."""

from __future__ import annotations

import hashlib

import pytest

from mbabench import run_discard
from mbabench.run_lock import TRAIN_LOCK
from mbabench.train import DISCARDED_BY_NO_RESUME, train_run

FAST = {"training.num_epochs": "1", "eval.episodes": "1", "eval.max_steps": "8"}


def _train(tmp_path, demos, **kw):
    return train_run("metaworld/drawer-open", "dp3", 0, "smoke", out=tmp_path / "runs", demos=demos, overrides=FAST,
                     progress=False, **kw)


def _files(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()
            if p.is_file() and p.name != TRAIN_LOCK}


def test_a_new_run_that_fails_before_its_first_checkpoint_gives_the_finished_run_back(tmp_path, toy_demos, toy_env,
                                                                                       monkeypatch):
    import mbabench.train as train

    folder = _train(tmp_path, toy_demos)
    finished = _files(folder)

    def out_of_memory(*args, **kwargs):
        raise RuntimeError("CUDA out of memory (a setting no check could refuse)")

    monkeypatch.setattr(train, "_epochs", out_of_memory)
    with pytest.raises(RuntimeError, match="out of memory"):
        _train(tmp_path, toy_demos, resume=False, overwrite=True)
    assert _files(folder) == finished
    monkeypatch.undo()

    run_discard.set_aside(folder, DISCARDED_BY_NO_RESUME)  # as a kill after the discard, before the first checkpoint
    assert not (folder / "result.json").exists()
    assert _train(tmp_path, toy_demos) == folder  # put back, and found finished: nothing is trained
    assert _files(folder) == finished

    _train(tmp_path, toy_demos, resume=False, overwrite=True)  # a new run that checkpoints: the old one goes
    assert not list(folder.glob(".discard*")) and not (folder / run_discard.RESTORING).exists()
    assert (folder / "result.json").exists()


NAMES = ("config.json", "checkpoint.pt", "evals.parquet", "result.json", "videos")


def _old_run(folder):
    folder.mkdir(parents=True)
    for name in NAMES[:-1]:
        (folder / name).write_text(f"old {name}")
    (folder / "videos").mkdir()
    (folder / "videos" / "epoch0000_episode00.mp4").write_text("old video")
    return _tree(folder)


def _tree(folder):
    """The run's files, outside the discard's own folders."""
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.relative_to(folder).parts[0].startswith(".")}


def _new_files(folder, checkpoint=False):
    (folder / "config.json").write_text("new config")
    (folder / "evals.parquet").write_text("new evals")
    (folder / "videos").mkdir(exist_ok=True)
    (folder / "videos" / "epoch0000_episode00.mp4").write_text("new video")
    if checkpoint:
        (folder / "checkpoint.pt").write_text("new checkpoint")


@pytest.mark.parametrize("stop", ["setting-aside", "set-aside", "new-files", "restoring", "restored-all-but-the-end"])
def test_a_kill_at_any_step_before_the_first_checkpoint_gives_the_old_run_back(tmp_path, stop):
    folder = tmp_path / "run"
    old = _old_run(folder)
    if stop == "setting-aside":  # two of the files moved when the kill came
        (folder / run_discard.DISCARDING).mkdir()
        for name in ("checkpoint.pt", "result.json"):
            (folder / name).rename(folder / run_discard.DISCARDING / name)
    else:
        run_discard.set_aside(folder, NAMES)
        assert _tree(folder) == {}
    if stop in ("new-files", "restoring", "restored-all-but-the-end"):
        _new_files(folder)
    if stop in ("restoring", "restored-all-but-the-end"):  # the put-back itself was killed part-way
        (folder / run_discard.DISCARDED).rename(folder / run_discard.RESTORING)
        (folder / "config.json").unlink()
        (folder / run_discard.RESTORING / "config.json").rename(folder / "config.json")
        if stop == "restored-all-but-the-end":
            run_discard.recover(folder, NAMES)
            (folder / run_discard.RESTORING).mkdir()  # as if killed before its last rmdir
    assert run_discard.recover(folder, NAMES)
    assert _tree(folder) == old
    assert sorted(p.name for p in folder.iterdir()) == sorted(NAMES)  # no discard folder left
    assert not run_discard.recover(folder, NAMES)  # nothing left to do


def test_a_kill_after_the_first_checkpoint_keeps_the_new_run(tmp_path):
    folder = tmp_path / "run"
    _old_run(folder)
    run_discard.set_aside(folder, NAMES)
    _new_files(folder, checkpoint=True)  # killed between the checkpoint and `complete`
    new = _tree(folder)
    assert not run_discard.recover(folder, NAMES)
    assert _tree(folder) == new and not (folder / run_discard.DISCARDED).exists()


def test_a_deletion_left_unfinished_blocks_nothing_and_is_not_taken_for_a_checkpoint(tmp_path):
    folder = tmp_path / "run"
    old = _old_run(folder)
    (folder / run_discard.GONE).mkdir()  # an earlier discard's deletion that could not finish
    run_discard.set_aside(folder, NAMES)
    _new_files(folder)  # no checkpoint yet
    assert run_discard.recover(folder, NAMES)  # the old run comes back: an old deletion is no checkpoint
    assert _tree(folder) == old
    run_discard.set_aside(folder, NAMES)
    (folder / run_discard.GONE).mkdir()
    (folder / run_discard.GONE / "held-open").write_text("a file the file system would not delete yet")
    _new_files(folder, checkpoint=True)
    run_discard.complete(folder)  # the first checkpoint's clean-up is not blocked by the leftover
    assert not (folder / run_discard.DISCARDED).exists() and (folder / "checkpoint.pt").read_text() == "new checkpoint"
