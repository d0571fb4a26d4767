"""The demo store: one zarr per task in DP3's layout, plus `data/object_pose`.

Layout (docs/protocol.md#data-layout-and-training-windows): `data/<key>` arrays concatenated over episodes along time, and
`meta/episode_ends` (int64 cumulative end index per episode). Keys use DP3's names: `point_cloud`
(T,N,6), `img` (T,H,W,3) uint8, `depth` (T,H,W), `state` (T,S), `action` (T,A), `full_state` (T,D)
where the simulator has one, and ours, `object_pose` (T,7) = xyz + wxyz quaternion read from the
simulator in the point-cloud frame. Writes are atomic: the store is built in a temp folder and
renamed into place, and `attrs['complete']` is set last, so a crash never leaves a store that
looks complete.

Integrity: zarr reads a missing chunk file as the fill value (zeros), so a damaged store would
train silently on zeros. At write time `attrs['integrity']` records, for every array, how many chunk
files were written and the CRC-32 of its decoded bytes; on open every loaded array is checked
against it (a directory listing and one CRC pass over data that is read anyway), and a mismatch is
an error naming the array. Stores without the record (DP3's own, or written before it existed) still open,
with a one-line notice on stderr.
"""

from __future__ import annotations

import sys
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import atomic_path

# DP3 stores episodes time-concatenated with chunks of 100 steps and Blosc zstd level 3.
CHUNK_STEPS = 100
REQUIRED_KEYS = ("state", "action")  # every policy reads these; the point cloud only DP3 (an imported DP dataset may lack it)
INTEGRITY_ATTR = "integrity"  # {"data/<key>" | "meta/episode_ends": {"chunks": n, "crc32": c}}


def array_crc32(arr: np.ndarray) -> int:
    """CRC-32 of an array's C-order bytes (what the reader gets back after decoding)."""
    return zlib.crc32(memoryview(np.ascontiguousarray(arr)).cast("B")) & 0xFFFFFFFF


def integrity_record(arr: np.ndarray, stored) -> dict[str, int]:
    """What `verify_array` checks later: chunk files written and the CRC-32 of the contents."""
    return {"chunks": int(stored.nchunks_initialized), "crc32": array_crc32(arr)}


def _regenerate_hint(path: Path) -> str:
    """The command that replaces a damaged store (`generate-demos` skips a complete one without --force)."""
    path = Path(path)
    name, _, seed = path.stem.partition(DEMO_SEED_MARK)
    return (f"regenerate it: mbabench generate-demos --tasks {path.parent.name}/{name}"
            + (f" --seed {seed}" if seed else "") + " --force")


def verify_array(path: Path, name: str, arr: np.ndarray, stored, record: dict) -> None:
    """Refuse an array whose chunk files or contents differ from what was written (names the array)."""
    found = int(stored.nchunks_initialized)
    if found != int(record["chunks"]):
        raise MbabenchError(f"{path}: {name} is damaged: {found} of its {record['chunks']} chunk files are present "
                            f"(missing chunks would read as zeros); {_regenerate_hint(path)}")
    if array_crc32(arr) != int(record["crc32"]):
        raise MbabenchError(f"{path}: {name} does not match the checksum recorded when the store was written "
                            f"(its contents changed); {_regenerate_hint(path)}")


DEMO_SEED_MARK = ".demo"  # data/metaworld/hammer.demo1.zarr: the demos of seed 1


def store_path(out: Path | str, task_id: str, seed: int = 0) -> Path:
    """`data/metaworld/hammer.zarr`: a task id and a generation seed name the store (never a timestamp).
    Seed 0, the default, keeps the plain name; another seed's demos (a second demo set of the task) sit
    beside it as `hammer.demo<seed>.zarr`, so demo sets never overwrite each other."""
    suite, name = task_id.split("/", 1)
    return Path(out) / suite / (f"{name}.zarr" if seed == 0 else f"{name}{DEMO_SEED_MARK}{seed}.zarr")


def _compressor():
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")


def write_store(path: Path | str, episodes: list[dict[str, np.ndarray]], attrs: dict[str, Any]) -> Path:
    """Write `episodes` (each a dict zarr-key -> (L, ...) array) as one complete zarr, atomically."""
    import zarr

    path = Path(path)
    if not episodes:
        raise MbabenchError(f"{path}: refusing to write a store with no episodes")
    keys = sorted(episodes[0])
    for i, ep in enumerate(episodes):
        if sorted(ep) != keys:
            raise MbabenchError(f"{path}: episode {i} has keys {sorted(ep)}, expected {keys}")
        lengths = {k: len(v) for k, v in ep.items()}
        if len(set(lengths.values())) != 1:
            raise MbabenchError(f"{path}: episode {i} has unequal lengths {lengths}")
    ends = np.cumsum([len(ep[keys[0]]) for ep in episodes]).astype(np.int64)
    integrity: dict[str, dict[str, int]] = {}
    # Every chunk is written, all-zero ones included (zarr 3 skips those by default), so a missing
    # chunk file always means damage.
    config = {"write_empty_chunks": True}
    with atomic_path(path, suffix=".zarr", folder=True) as tmp:
        root = zarr.open_group(str(tmp), mode="w")
        data = root.create_group(C.ZARR_DATA)
        for k in keys:
            arr = np.concatenate([ep[k] for ep in episodes], axis=0)
            chunks = (min(CHUNK_STEPS, len(arr)),) + arr.shape[1:]
            stored = data.create_array(k, data=arr, chunks=chunks, compressors=[_compressor()], config=config)
            integrity[f"{C.ZARR_DATA}/{k}"] = integrity_record(arr, stored)
        meta = root.create_group(C.ZARR_META)
        stored = meta.create_array(C.ZARR_EPISODE_ENDS, data=ends, config=config)
        integrity[f"{C.ZARR_META}/{C.ZARR_EPISODE_ENDS}"] = integrity_record(ends, stored)
        root.attrs.update({**attrs, "num_episodes": len(episodes), "num_steps": int(ends[-1]), INTEGRITY_ATTR: integrity})
        root.attrs["complete"] = True  # set last: the marker that the store is whole
    return path


def is_complete(path: Path | str) -> bool:
    """True when a finished store exists at `path` (partial temp folders never count)."""
    import zarr

    path = Path(path)
    if not path.is_dir():
        return False
    try:
        return bool(zarr.open_group(str(path), mode="r").attrs.get("complete", False))
    except Exception:
        return False


class DemoStore:
    """Read-only view of one store, loaded into memory (demos are MBs to a few GBs).

    Accepts our stores and DP3's own (which lack `object_pose`, `attrs['complete']` and the
    integrity record; those open with a notice on stderr). Every loaded array of a store with an
    integrity record is verified (module docstring).
    """

    def __init__(self, path: Path | str, keys: tuple[str, ...] | None = None):
        import zarr

        self.path = Path(path)
        if not self.path.exists():
            raise MbabenchError(f"demo store not found: {self.path} (generate it with `mbabench generate-demos`)")
        try:
            root = zarr.open_group(str(self.path), mode="r")
            data, meta = root[C.ZARR_DATA], root[C.ZARR_META]
            ends = np.asarray(meta[C.ZARR_EPISODE_ENDS][:], dtype=np.int64)
            available = sorted(data.array_keys())
        except KeyError as e:
            raise MbabenchError(f"{self.path}: not a DP3-layout zarr (missing {e})") from None
        except Exception as e:
            raise MbabenchError(f"{self.path}: unreadable zarr ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
        self.attrs = dict(root.attrs)
        if "complete" in self.attrs and not self.attrs["complete"]:
            raise MbabenchError(f"{self.path}: incomplete store (a crashed write); delete it and regenerate")
        integrity = self.attrs.get(INTEGRITY_ATTR)
        if integrity is None:
            print(f"notice: {self.path}: no integrity record (written by DP3 or by an mbabench without store checksums), "
                  "so missing or damaged chunks cannot be detected", file=sys.stderr, flush=True)
        else:
            ends_name = f"{C.ZARR_META}/{C.ZARR_EPISODE_ENDS}"
            if ends_name in integrity:
                verify_array(self.path, ends_name, ends, meta[C.ZARR_EPISODE_ENDS], integrity[ends_name])
        missing = [k for k in REQUIRED_KEYS if k not in available]
        if missing:
            raise MbabenchError(f"{self.path}: missing data key(s) {', '.join(missing)}; has {', '.join(available)}")
        if len(ends) == 0 or np.any(np.diff(ends) <= 0) or ends[0] <= 0:
            raise MbabenchError(f"{self.path}: meta/episode_ends is empty or not strictly increasing")
        self.episode_ends = ends
        self.available = tuple(available)
        wanted = available if keys is None else list(keys)
        self.arrays: dict[str, np.ndarray] = {}
        for k in wanted:
            if k not in available:
                raise MbabenchError(f"{self.path}: has no data/{k} (has {', '.join(available)})")
            try:
                arr = np.asarray(data[k][:])
            except Exception as e:
                raise MbabenchError(f"{self.path}: data/{k} is corrupt ({type(e).__name__})") from None
            if len(arr) != ends[-1]:
                raise MbabenchError(f"{self.path}: data/{k} has {len(arr)} steps but episode_ends says {ends[-1]}")
            if integrity is not None:
                name = f"{C.ZARR_DATA}/{k}"
                if name not in integrity:
                    raise MbabenchError(f"{self.path}: {name} is not in the store's integrity record (added after writing?)")
                verify_array(self.path, name, arr, data[k], integrity[name])
            self._check_finite(k, arr)
            self.arrays[k] = arr

    def _check_finite(self, key: str, arr: np.ndarray) -> None:
        """A NaN or inf in a demo trains to a NaN loss or a normalizer of NaNs: refuse it at load, naming
        the array and the first episode that holds one."""
        if not np.issubdtype(arr.dtype, np.floating) or np.isfinite(arr.sum(dtype=np.float64)):
            return  # a float64 sum of finite demo values stays finite: one pass, no temporary array
        bad = ~np.isfinite(arr.reshape(len(arr), -1)).all(axis=1)
        step = int(np.argmax(bad))
        episode = int(np.searchsorted(self.episode_ends, step, side="right"))
        raise MbabenchError(f"{self.path}: data/{key} holds NaN or inf values ({int(bad.sum())} step(s), the first in "
                            f"episode {episode} at its step {step - self.episode_slice(episode).start}); "
                            f"{_regenerate_hint(self.path)}")

    @property
    def num_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def num_steps(self) -> int:
        return int(self.episode_ends[-1])

    def episode_slice(self, i: int) -> slice:
        start = 0 if i == 0 else int(self.episode_ends[i - 1])
        return slice(start, int(self.episode_ends[i]))

    def episode(self, i: int) -> dict[str, np.ndarray]:
        s = self.episode_slice(i)
        return {k: v[s] for k, v in self.arrays.items()}


def episode_actions(path: Path | str, task_id: str) -> list[dict]:
    """Each episode of a `generate-demos` store as its reset seed (`attrs['episode_seeds']`) and actions:
    replaying them in the task's env gives back the recorded episodes (MuJoCo is deterministic)."""
    store = DemoStore(path, keys=(C.ZARR_KEY[C.ACTION],))
    if store.attrs.get("task", task_id) != task_id:
        raise MbabenchError(f"{path} holds demos of {store.attrs['task']}, not {task_id}")
    seeds = store.attrs.get("episode_seeds")
    if not seeds or len(seeds) != store.num_episodes:
        raise MbabenchError(f"{path}: no episode_seeds for its {store.num_episodes} episodes (not made by generate-demos?)")
    return [{"seed": int(s), "actions": store.episode(i)[C.ZARR_KEY[C.ACTION]]} for i, s in enumerate(seeds)]
