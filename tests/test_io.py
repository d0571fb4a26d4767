"""Checkpoint loading errors: one line, the path, the cause, never a cut word."""

import os
import re

import pandas as pd
import pytest
import torch

from mbabench.errors import MbabenchError
from mbabench.io import torch_load


class _Evil:
    def __reduce__(self):
        return (os.system, ("true",))


@pytest.mark.parametrize("make, cause", [
    (lambda p: p.write_bytes(b"garbage"), "UnpicklingError: Unsupported operand"),
    (lambda p: torch.save({"x": _Evil()}, p), "it would unpickle code, which mbabench never loads"),
    (lambda p: p.write_bytes(open(_good(p), "rb").read()[:200]), "RuntimeError: PytorchStreamReader failed reading zip archive"),
])
def test_bad_checkpoints_say_corrupt_or_not_a_mbabench_checkpoint(tmp_path, make, cause):
    path = tmp_path / "checkpoint.pt"
    make(path)
    with pytest.raises(MbabenchError) as e:
        torch_load(path)
    msg = str(e.value)
    assert msg.startswith(f"corrupt or not a mbabench checkpoint: {path} (") and cause in msg
    assert len(msg.splitlines()) == 1 and "Re-running" not in msg
    assert len(msg.replace(str(path), "PATH")) < 250  # the cause is cut short, whatever the temp folder's length


def _good(p):
    good = p.with_name("good.pt")
    torch.save({"a": torch.zeros(3)}, good)
    return good


def test_a_file_write_never_replaces_a_folder_or_goes_through_a_file(tmp_path):
    """`--out results/experts` (a folder of earlier results) for a file output must not swap the folder,
    and its contents, for one file."""
    from mbabench.io import write_json, write_parquet

    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.parquet").write_text("earlier results")
    for write in (lambda: write_json(victim, {"a": 1}), lambda: write_parquet(pd.DataFrame({"a": [1]}), victim)):
        with pytest.raises(MbabenchError, match="victim is a folder: give a file path"):
            write()
    assert (victim / "keep.parquet").read_text() == "earlier results"
    with pytest.raises(MbabenchError, match="a file stands where a folder of its path should be"):
        write_json(victim / "keep.parquet" / "x.json", {})
    assert not list(tmp_path.glob(".*")) and not list(victim.glob(".*"))  # no temp files left behind


def test_a_folder_write_killed_between_its_renames_or_mid_copy_leaves_nothing_behind(tmp_path):
    """A kill between moving the old store aside and moving the new one in leaves only `.X.old`: the next
    write puts it back first (so a reader is never left without a store by a failed rewrite), and the
    temp copies of killed writers do not pile up (a DexArt store is hundreds of MB)."""
    import os
    import time

    from mbabench.io import STALE_TMP_S, atomic_path

    store = tmp_path / "task.zarr"
    aside = tmp_path / ".task.zarr.old"
    aside.mkdir()
    (aside / "zarr.json").write_text("the previous store")
    killed = tmp_path / ".task.zarr.abc123.zarr.tmp"  # what tempfile names a folder write's copy
    killed.mkdir()
    (killed / "half").write_text("x")
    live = tmp_path / ".task.zarr.def456.zarr.tmp"  # another writer's copy, still young
    live.mkdir()
    old_time = time.time() - STALE_TMP_S - 60
    os.utime(killed, (old_time, old_time))

    class Failed(Exception):
        pass

    with pytest.raises(Failed):
        with atomic_path(store, suffix=".zarr", folder=True) as tmp:
            tmp.mkdir()
            raise Failed  # this write fails too: the store put back is all there is
    assert (store / "zarr.json").read_text() == "the previous store" and not aside.exists()
    assert not killed.exists() and live.exists()


def test_appending_to_a_damaged_log_is_one_line_and_keeps_the_file(tmp_path):
    from mbabench.io import append_parquet

    log = tmp_path / "evals.parquet"
    log.write_bytes(b"PAR1 cut short by a full disk")
    with pytest.raises(MbabenchError, match=r"evals.parquet: not a readable Parquet file \(\w+\); nothing was appended"):
        append_parquet(log, [{"epoch": 1}])
    assert log.read_bytes() == b"PAR1 cut short by a full disk"
    log.unlink()
    append_parquet(log, [{"epoch": 0}])
    append_parquet(log, [{"epoch": 1}])
    assert pd.read_parquet(log)["epoch"].tolist() == [0, 1]


def test_every_damaged_parquet_a_verb_reads_is_one_line(tmp_path):
    """The run logs, the checkpoint's log cut-back, a PPO expert's log and a summary read through io.read_parquet."""
    from mbabench.checkpoint import truncate_log
    from mbabench.experts.ppo import LOG, training_log
    from mbabench.report.aggregation import read_summary
    from mbabench.results import read_table

    for name in ("evals.parquet", LOG, "summary.parquet"):
        (tmp_path / name).write_bytes(b"PAR1 cut short")
    for read, then in ((lambda: read_table(tmp_path, "evals.parquet"), ""),
                       (lambda: truncate_log(tmp_path / "evals.parquet", "epoch", 3), "; the log was not cut back"),
                       (lambda: training_log(tmp_path), ""), (lambda: read_summary(tmp_path / "summary.parquet"), "")):
        with pytest.raises(MbabenchError, match=r"\.parquet: not a readable Parquet file \(\w+\)" + re.escape(then)):
            read()
    assert (tmp_path / "evals.parquet").read_bytes() == b"PAR1 cut short"
