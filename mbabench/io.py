"""Atomic writes: a crash leaves either the old file or the new one, never half of either.

A write refused by the system (read-only file system, no space left, no permission) is a one-line
error naming the path (`write_error`); `check_writable_dir` tries an output folder before hours of
work go into filling it.
"""

from __future__ import annotations

import errno
import glob
import json
import os
import shutil
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator


# The system's refusals of a write, in the words the one-line error uses.
WRITE_REFUSALS = {errno.EROFS: "read-only file system", errno.ENOSPC: "no space left on the device",
                  errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
                  errno.EDQUOT: "disk quota exceeded", errno.EFBIG: "file too large"}


def write_error(path: Path | str, e: OSError):
    """The MbabenchError for an OSError met writing `path`, or None when it is not a write refusal."""
    from mbabench.errors import MbabenchError

    reason = WRITE_REFUSALS.get(e.errno)
    return MbabenchError(f"cannot write {path}: {reason}") if reason else None


@contextmanager
def refused_writes(path: Path | str) -> Iterator[None]:
    """Turn a write refusal inside the block into a one-line error naming `path` (other errors pass)."""
    try:
        yield
    except OSError as e:
        error = write_error(path, e)
        if error is None:
            raise
        raise error from None


def check_writable_dir(path: Path | str) -> Path:
    """Refuse an output folder this process cannot write in, creating nothing: a probe file is made and
    removed in `path`, or in its nearest existing parent when `path` does not exist yet."""
    from mbabench.errors import MbabenchError

    path = Path(path)
    existing = next(p for p in (path.absolute(), *path.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise MbabenchError(f"cannot write {path}: {existing} is a file, not a folder")
    with refused_writes(path):
        fd, probe = tempfile.mkstemp(prefix=".mbabench-write-check.", dir=existing)
        os.close(fd)
        os.unlink(probe)
    return path


def check_writable_file(path: Path | str) -> Path:
    """Refuse a file output that is a folder or whose folder cannot be written (creating nothing)."""
    from mbabench.errors import MbabenchError

    path = Path(path)
    if path.is_dir():
        raise MbabenchError(f"{path} is a folder: give a file path")
    check_writable_dir(path.parent)
    return path


def remove_cut_writes(folder: Path | str, names) -> None:
    """Remove the temp files that `atomic_path` writes of `names` in `folder` and that a process killed
    mid-write (SIGKILL, a node lost) left behind; each can be as big as the file, a checkpoint. Only
    for a caller that is the sole writer of those files (the trainer, under its lock)."""
    for name in names:
        for tmp in Path(folder).glob(f".{name}.*.tmp"):
            if tmp.is_file():
                tmp.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: Path | str, suffix: str = "", folder: bool = False) -> Iterator[Path]:
    """Yield a temp path in the target's folder; on success rename it over `path`: a file, or with
    `folder` a folder (a zarr store). A target of the other kind is refused before anything is written
    (an `--out` naming an existing folder must not be swapped for a file, with the folder's contents)."""
    from mbabench.errors import MbabenchError

    path = Path(path)
    if not folder and path.is_dir():
        raise MbabenchError(f"{path} is a folder: give a file path")
    if folder and path.exists() and not path.is_dir():
        raise MbabenchError(f"{path} is a file, not a folder")
    try:
        with refused_writes(path):
            path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise MbabenchError(f"cannot write {path}: a file stands where a folder of its path should be") from None
    if folder:
        _recover_folder_swap(path, suffix)
    with refused_writes(path):
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix + ".tmp", dir=path.parent)
        os.close(fd)
        tmp_path = Path(tmp)
        tmp_path.unlink()  # the writer creates it (a file or a folder)
        try:
            yield tmp_path
            if folder and path.is_dir() and not path.is_symlink():
                # os.replace cannot overwrite a non-empty folder: move the old one aside first.
                old = path.with_name(f".{path.name}.old")
                shutil.rmtree(old, ignore_errors=True)
                os.replace(path, old)
                os.replace(tmp_path, path)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp_path, path)
        finally:
            if tmp_path.is_dir():
                shutil.rmtree(tmp_path, ignore_errors=True)
            elif tmp_path.exists():
                tmp_path.unlink()


STALE_TMP_S = 3600.0  # a folder write's temp copy untouched this long belongs to a killed writer


def _recover_folder_swap(path: Path, suffix: str) -> None:
    """Undo what a kill mid-write of a folder left: the old folder moved aside with no new one in its place
    (killed between the two renames) is put back, and temp copies of killed writers are removed once they
    are an hour old (a live writer's copy is younger: a store is written in seconds to minutes)."""
    old = path.with_name(f".{path.name}.old")
    if old.is_dir() and not path.exists():
        os.replace(old, path)
    now = time.time()
    for stale in path.parent.glob(f".{glob.escape(path.name)}.*{suffix}.tmp"):
        try:
            if stale.is_dir() and now - stale.stat().st_mtime > STALE_TMP_S:
                shutil.rmtree(stale, ignore_errors=True)
        except OSError:  # another process removed it first
            pass


def ensure_dir(path: Path | str) -> Path:
    """`path` as an existing folder (created if missing); a file in the way is a one-line error."""
    from mbabench.errors import MbabenchError

    path = Path(path)
    try:
        with refused_writes(path):
            path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        # name the file in the way: `path` itself or one of its parents
        blocker = next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), path)
        raise MbabenchError(f"{blocker} is a file, not a folder") from None
    return path


def write_text(path: Path | str, text: str) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())


def write_json(path: Path | str, obj: Any) -> None:
    write_text(path, json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")


def read_json(path: Path | str) -> Any:
    from mbabench.errors import MbabenchError

    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise MbabenchError(f"file not found: {path}") from None
    except IsADirectoryError:
        raise MbabenchError(f"{path} is a folder, not a JSON file") from None
    except UnicodeDecodeError:
        raise MbabenchError(f"{path}: corrupt JSON (not UTF-8 text)") from None
    except json.JSONDecodeError as e:
        # As json's own text: e.msg may end in "at" ("Unterminated string starting at: line 3, column 3").
        raise MbabenchError(f"{path}: corrupt JSON ({e.msg}: line {e.lineno}, column {e.colno})") from None


def _fsync(path: Path) -> None:
    """Flush a written temp file to the storage before it is renamed into place: after a node crash the
    rename may survive while unflushed data does not, leaving a checkpoint or log cut short."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def torch_save(obj: Any, path: Path | str) -> None:
    import torch

    with atomic_path(path) as tmp:
        torch.save(obj, tmp)
        _fsync(tmp)


def torch_load(path: Path | str, map_location: str = "cpu") -> Any:
    """Load a checkpoint of plain tensors/containers only (`weights_only=True`: no code runs)."""
    import torch

    from mbabench.errors import MbabenchError

    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise MbabenchError(f"checkpoint not found: {path}") from None
    except Exception as e:  # pickle errors, truncated zip, ...
        raise MbabenchError(f"corrupt or not a mbabench checkpoint: {path} ({checkpoint_error_cause(e)})") from None


def checkpoint_error_cause(e: Exception) -> str:
    """PyTorch's reason in a few words, never cut inside a word.

    A refused weights-only load carries a page of advice; its one useful line is the unpickler's
    finding ("Unsupported operand 103" for bytes that are not a pickle, "unsupported GLOBAL
    posix.system" for a pickle that would run code).
    """
    text = str(e).strip()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if text.startswith("Weights only load failed"):
        # The finding is the unpickler's own line; the numbered advice around it varies across torch versions.
        finding = [ln.removeprefix("WeightsUnpickler error: ") for ln in lines[1:]
                   if not ln.startswith(("Please file", "Check the documentation", "Re-running", "(1)", "(2)"))]
        finding.sort(key=lambda ln: "GLOBAL" not in ln)  # a global that would run code, first
        reason = finding[0] if finding else "not a weights-only pickle"
        if "GLOBAL" in reason:
            reason = "it would unpickle code, which mbabench never loads: " + reason
    else:
        reason = lines[0] if lines else ""
    if len(reason) > 160:
        reason = reason[:160].rsplit(" ", 1)[0] + " ..."
    return f"{type(e).__name__}: {reason}" if reason else type(e).__name__


def write_parquet(df, path: Path | str) -> None:
    with atomic_path(path, suffix=".parquet") as tmp:
        df.to_parquet(tmp, index=False)
        _fsync(tmp)


def read_parquet(path: Path | str, then: str = ""):
    """A Parquet file as a DataFrame; a damaged or foreign file is a one-line error ending in `then` (what was not
    done), never pyarrow's long and many-typed exceptions. The file is left as it is, for the user to look at."""
    import pandas as pd

    from mbabench.errors import MbabenchError

    try:
        return pd.read_parquet(path)
    except Exception as e:
        raise MbabenchError(f"{path}: not a readable Parquet file ({type(e).__name__}){then}") from None


def append_parquet(path: Path | str, rows: list[dict]) -> None:
    """Append rows to a small Parquet log by rewrite + rename (logs are KBs; atomicity beats speed)."""
    import pandas as pd

    path = Path(path)
    new = pd.DataFrame(rows)
    if path.exists():
        new = pd.concat([read_parquet(path, "; nothing was appended"), new], ignore_index=True)
    write_parquet(new, path)


def load_yaml(text: str):
    """`yaml.safe_load`, except that a key given twice in one mapping is an error: YAML keeps the last
    one silently, so a study with `profile: smoke` and later `profile: paper` would plan paper runs, and
    a task entry with two `eval_steps` would use the second."""
    import yaml

    class UniqueKeys(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *defaults`: the parent flattens it
                    continue
                key = self.construct_object(key_node, deep=deep)
                try:
                    duplicate = key in seen
                    seen.add(key)
                except TypeError:  # an unhashable key: SafeLoader's own error says so
                    continue
                if duplicate:
                    raise yaml.constructor.ConstructorError(None, None, f"key {key!r} given twice", key_node.start_mark)
            return super().construct_mapping(node, deep)

    return yaml.load(text, Loader=UniqueKeys)
