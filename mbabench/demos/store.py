"""The demo store: one zarr per task in DP3's layout, plus `data/object_pose`.

Layout (docs/protocol.md §0-§1): `data/<key>` arrays concatenated over episodes along time, and
`meta/episode_ends` (int64 cumulative end index per episode). Keys use DP3's names: `point_cloud`
(T,N,6), `img` (T,H,W,3) uint8, `depth` (T,H,W), `state` (T,S), `action` (T,A), `full_state` (T,D)
where the simulator has one, and ours, `object_pose` (T,7) = xyz + wxyz quaternion read from the
simulator in the point-cloud frame. Writes are atomic: the store is built in a temp folder and
renamed into place, and `attrs['complete']` is set last, so a crash never leaves a store that
looks complete.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import atomic_path

# DP3 stores episodes time-concatenated with chunks of 100 steps and Blosc zstd level 3.
CHUNK_STEPS = 100
REQUIRED_KEYS = ("point_cloud", "state", "action")


def store_path(out: Path | str, task_id: str) -> Path:
    """`data/metaworld/hammer.zarr`: a task id names its store (never a timestamp)."""
    suite, name = task_id.split("/", 1)
    return Path(out) / suite / f"{name}.zarr"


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
    with atomic_path(path, suffix=".zarr") as tmp:
        root = zarr.open_group(str(tmp), mode="w")
        data = root.create_group(C.ZARR_DATA)
        for k in keys:
            arr = np.concatenate([ep[k] for ep in episodes], axis=0)
            chunks = (min(CHUNK_STEPS, len(arr)),) + arr.shape[1:]
            data.create_array(k, data=arr, chunks=chunks, compressors=[_compressor()])
        meta = root.create_group(C.ZARR_META)
        meta.create_array(C.ZARR_EPISODE_ENDS, data=ends)
        root.attrs.update({**attrs, "num_episodes": len(episodes), "num_steps": int(ends[-1])})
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

    Accepts our stores and DP3's own (which lack `object_pose` and `attrs['complete']`).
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
            self.arrays[k] = arr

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
