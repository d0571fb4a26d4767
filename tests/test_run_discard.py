"""`train --no-resume` keeps the run it discards until the new run's first checkpoint: a new run that
fails before it (a setting that passes every check and still cannot train, a Ctrl-C, a kill) gives the
old run back, byte for byte."""

from __future__ import annotations

import hashlib

import pytest

from mbabench import run_discard
from mbabench.run_lock import TRAIN_LOCK
from mbabench.train import TRAINER_FILES, train_run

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

    run_discard.set_aside(folder, TRAINER_FILES)  # as a kill after the discard, before the first checkpoint
    assert not (folder / "result.json").exists()
    assert _train(tmp_path, toy_demos) == folder  # put back, and found finished: nothing is trained
    assert _files(folder) == finished

    _train(tmp_path, toy_demos, resume=False, overwrite=True)  # a new run that checkpoints: the old one goes
    assert not list(folder.glob(f"{run_discard.PREFIX}*"))
    assert (folder / "result.json").exists()
