"""Demo stores as LeRobotDatasets (layout v3.0) and back, for researchers who train from LeRobot.

Written with pyarrow and imageio rather than through the `lerobot-dataset` package: its pins (numpy
< 2.3, huggingface-hub < 0.36, opencv-python-headless beside our opencv-python) would replace
packages this project runs on; docs/lerobot.md says how its reader was checked against these files.

Layout (one dataset per task, one episode per demo, one Parquet file and one MP4 per episode):

    meta/info.json                          codebase_version v3.0, fps, features, paths
    meta/tasks.parquet                      the task id, index 0
    meta/episodes/chunk-000/file-000.parquet  per episode: length, frame range, file and video positions
    meta/stats.json                         min / max / mean / std / count per feature
    data/chunk-000/file-NNN.parquet         one row per frame: the features + timestamp, frame_index, ...
    videos/observation.image/chunk-000/file-NNN.mp4   H.264 yuv420p

Features: `action`, `observation.state` (DP3's agent_pos), `observation.image` (video),
`observation.point_cloud` (N, 6), `observation.depth`, `observation.object_pose` (7: xyz + wxyz),
`observation.environment_state` (DP3's full_state), `observation.imagined_robot` (DexArt), and
`object_motion` (9): the pose `action` leads to as MBA's target (position + 6D rotation of the next
frame's object pose, the episode's last pose at its end; mbabench.demos.dataset, motion_lead 1).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.demos.store import DemoStore, store_path, write_store
from mbabench.errors import MbabenchError
from mbabench.io import atomic_path
from mbabench.rotations import pose7_to_pose9

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DEFAULT_FPS = 10
VIDEO_KEY = "observation.image"
MOTION_KEY = "object_motion"
# zarr key -> LeRobot feature; a key not listed travels as `observation.<key>`
FEATURE = {"action": "action", "state": "observation.state", "img": VIDEO_KEY, "point_cloud": "observation.point_cloud",
           "depth": "observation.depth", "object_pose": "observation.object_pose",
           "full_state": "observation.environment_state", "imagin_robot": "observation.imagined_robot"}
ZARR_KEY_OF = {v: k for k, v in FEATURE.items()}
INDEX_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64",
                  "task_index": "int64"}
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
# What each policy reads besides action and state (the import refuses a dataset without it).
NEEDS = {"dp": (VIDEO_KEY,), "dp3": ("observation.point_cloud",), "mba": ("observation.object_pose",)}
MAX_FPS = 1000  # frames per second of the exported videos; ffmpeg's encoder fails far above it


def feature_name(zarr_key: str) -> str:
    return FEATURE.get(zarr_key, f"observation.{zarr_key}")


def zarr_key(feature: str) -> str | None:
    """The store key a feature came from (None for derived or bookkeeping columns)."""
    if feature in ZARR_KEY_OF:
        return ZARR_KEY_OF[feature]
    return feature.removeprefix("observation.") if feature.startswith("observation.") else None


def motion_target(pose: np.ndarray) -> np.ndarray:
    """(L, 7) poses of one episode -> (L, 9): frame k's target is the pose at k + 1 (clipped to the episode)."""
    nxt = np.minimum(np.arange(len(pose)) + 1, len(pose) - 1)
    return pose7_to_pose9(pose[nxt].astype(np.float32))


def _features(store: DemoStore, fps: int) -> dict[str, dict]:
    feats = {}
    for key, arr in store.arrays.items():
        name = feature_name(key)
        if name == VIDEO_KEY:
            h, w = arr.shape[1:3]
            feats[name] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                           "info": {"video.height": h, "video.width": w, "video.codec": "h264",
                                    "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                                    "video.channels": 3, "has_audio": False}}
        else:
            feats[name] = {"dtype": "float32", "shape": list(arr.shape[1:]), "names": None}
    if "object_pose" in store.arrays:
        feats[MOTION_KEY] = {"dtype": "float32", "shape": [9], "names": ["x", "y", "z", "r1", "r2", "r3", "r4", "r5", "r6"]}
    for name, dtype in INDEX_FEATURES.items():
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _column(arr: np.ndarray):
    """(T, *shape) -> a pyarrow column as HF datasets stores it: a scalar, a fixed-size list for 1-d
    features, nested lists for 2-d and 3-d ones (datasets' Array2D / Array3D)."""
    import pyarrow as pa

    flat = pa.array(np.ascontiguousarray(arr).reshape(-1))
    if arr.ndim == 1:
        return flat
    if arr.ndim == 2:
        return pa.FixedSizeListArray.from_arrays(flat, arr.shape[1])
    col = flat
    for size in reversed(arr.shape[1:]):
        col = pa.FixedSizeListArray.from_arrays(col, size)
    return col.cast(_nested_list_type(pa.from_numpy_dtype(arr.dtype), arr.ndim - 1))


def _nested_list_type(value, depth: int):
    import pyarrow as pa

    for _ in range(depth):
        value = pa.list_(value)
    return value


def _write_video(path: Path, frames: np.ndarray, fps: int) -> None:
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    # crf 10: near-lossless, still yuv420p H.264 so browsers and LeRobot's decoders play it
    with imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                            macro_block_size=1, ffmpeg_log_level="error", output_params=["-crf", "10"]) as w:
        for frame in frames:
            w.append_data(frame)


POINT_SETS = ("point_cloud", "imagin_robot")  # (T, points, channels): the points have no order


def _stats(values: np.ndarray, key: str = "") -> dict[str, list]:
    """One feature's statistics, as LeRobot's normalizers read them: per channel for the image (on
    [0, 1], shaped (3, 1, 1)) and for point sets, over every pixel for depth, per component otherwise."""
    if key == "img":
        v, shape = values.reshape(-1, 3).astype(np.float64) / 255.0, (3, 1, 1)
    elif key in POINT_SETS:
        v, shape = values.reshape(-1, values.shape[-1]).astype(np.float64), (values.shape[-1],)
    elif key == "depth":
        v, shape = values.reshape(-1, 1).astype(np.float64), (1,)
    else:
        v, shape = values.astype(np.float64), values.shape[1:]
    return {"min": v.min(0).reshape(shape).tolist(), "max": v.max(0).reshape(shape).tolist(),
            "mean": v.mean(0).reshape(shape).tolist(), "std": v.std(0).reshape(shape).tolist(), "count": [len(values)]}


def _write_episode(root: Path, ep: int, frames: dict[str, np.ndarray], start: int, task_id: str, fps: int) -> dict:
    """Episode `ep` (its frames from global index `start`) as its own Parquet file and MP4 -> its metadata row."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    length = len(frames["action"])
    chunk, file = divmod(ep, CHUNKS_SIZE)
    columns = {feature_name(k): _column(v.astype(np.float32)) for k, v in frames.items() if feature_name(k) != VIDEO_KEY}
    if "object_pose" in frames:
        columns[MOTION_KEY] = _column(motion_target(frames["object_pose"]))
    columns |= {"timestamp": pa.array(np.arange(length, dtype=np.float32) / fps),
                "frame_index": pa.array(np.arange(length, dtype=np.int64)),
                "episode_index": pa.array(np.full(length, ep, dtype=np.int64)),
                "index": pa.array(np.arange(start, start + length, dtype=np.int64)),
                "task_index": pa.array(np.zeros(length, dtype=np.int64))}
    path = root / DATA_PATH.format(chunk_index=chunk, file_index=file)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(columns), path)
    row = {"episode_index": ep, "tasks": [task_id], "length": length, "data/chunk_index": chunk, "data/file_index": file,
           "dataset_from_index": start, "dataset_to_index": start + length}
    if "img" in frames:
        _write_video(root / VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=chunk, file_index=file), frames["img"], fps)
        row |= {f"videos/{VIDEO_KEY}/chunk_index": chunk, f"videos/{VIDEO_KEY}/file_index": file,
                f"videos/{VIDEO_KEY}/from_timestamp": 0.0, f"videos/{VIDEO_KEY}/to_timestamp": length / fps}
    return row | {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}


def _info(store: DemoStore, task_id: str, fps: int) -> dict:
    return {"codebase_version": CODEBASE_VERSION, "robot_type": task_id.split("/")[0], "total_episodes": store.num_episodes,
            "total_frames": store.num_steps, "total_tasks": 1, "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200, "fps": fps, "splits": {"train": f"0:{store.num_episodes}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH if "img" in store.arrays else None,
            "features": _features(store, fps), "mbabench": {"task": task_id, "source_attrs": _plain_attrs(store.attrs)}}


def export_store(store_path: Path | str, out: Path | str, task_id: str, fps: int = DEFAULT_FPS) -> Path:
    """Write the demo store at `store_path` as a LeRobotDataset at `out` (atomically: all or nothing)."""
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not 1 <= fps <= MAX_FPS:
        raise MbabenchError(f"--fps must be an integer from 1 to {MAX_FPS}, got {fps}")
    store = DemoStore(store_path)
    out = Path(out)
    with atomic_path(out, folder=True) as tmp:
        episodes = [_write_episode(tmp, i, store.episode(i), int(store.episode_slice(i).start), task_id, fps)
                    for i in range(store.num_episodes)]
        (tmp / EPISODES_PATH).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(episodes), tmp / EPISODES_PATH)
        pd.DataFrame({"task_index": [0]}, index=pd.Index([task_id], name="task")).to_parquet(tmp / "meta" / "tasks.parquet")
        stats = {feature_name(k): _stats(v, k) for k, v in store.arrays.items()}
        if "object_pose" in store.arrays:
            stats[MOTION_KEY] = _stats(np.concatenate([motion_target(store.episode(i)["object_pose"])
                                                       for i in range(store.num_episodes)]))
        _write_json(tmp / "meta" / "stats.json", stats)
        _write_json(tmp / "meta" / "info.json", _info(store, task_id, fps))
    return out


def _plain_attrs(attrs: dict) -> dict:
    """The store's attributes a reader may want (task, suite version, synthetic flag), without its checksums."""
    return {k: v for k, v in attrs.items() if k not in ("integrity", "complete")}


def _write_json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2))


# -- reading (any v3.x LeRobotDataset, several episodes per file included) and importing --

def _to_numpy(col, shape: tuple[int, ...]) -> np.ndarray:
    """A pyarrow column of scalars or (nested) lists -> (T, *shape)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    n = len(col)
    while pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type) or pa.types.is_large_list(col.type):
        col = pc.list_flatten(col)
    values = col.to_numpy(zero_copy_only=False)
    return values.reshape((n,) if tuple(shape) == (1,) else (n, *shape))


def read_info(root: Path) -> dict:
    path = root / "meta" / "info.json"
    if not path.is_file():
        raise MbabenchError(f"{root}: not a LeRobotDataset (no meta/info.json)")
    try:
        info = json.loads(path.read_text())
        version, features = str(info["codebase_version"]), info["features"]
    except (ValueError, KeyError, TypeError) as e:
        raise MbabenchError(f"{path}: unreadable LeRobot metadata ({type(e).__name__}: {e})") from None
    if not version.startswith("v3."):
        raise MbabenchError(f"{root}: a LeRobotDataset {version}; this reader reads v3.x (convert it with LeRobot's "
                            "convert_dataset_v21_to_v30 first)")
    if not isinstance(features, dict):
        raise MbabenchError(f"{path}: `features` is not a mapping")
    return info


def _parquet(folder: Path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    paths = sorted(folder.glob("*/*.parquet"))
    if not paths:
        raise MbabenchError(f"{folder}: no Parquet files (a LeRobotDataset v3 keeps them in chunk-*/file-*.parquet)")
    try:
        return pa.concat_tables([pq.read_table(p) for p in paths], promote_options="default")
    except Exception as e:
        raise MbabenchError(f"{folder}: unreadable Parquet ({type(e).__name__}: {str(e).splitlines()[0][:160]})") from None


def _video_frames(root: Path, info: dict, key: str, episodes: list[dict], fps: float) -> list[np.ndarray]:
    """Each episode's frames of video feature `key`, cut from its file by the episode's timestamps."""
    import imageio.v2 as imageio

    decoded: dict[Path, np.ndarray] = {}
    out = []
    for ep in episodes:
        path = root / info["video_path"].format(video_key=key, chunk_index=int(ep[f"videos/{key}/chunk_index"]),
                                                file_index=int(ep[f"videos/{key}/file_index"]))
        if path not in decoded:
            if not path.is_file():
                raise MbabenchError(f"{root}: episode {ep['episode_index']}'s video {path.relative_to(root)} is missing")
            with imageio.get_reader(path, format="FFMPEG") as r:
                decoded[path] = np.stack([np.asarray(f) for f in r])
        first = int(round(float(ep[f"videos/{key}/from_timestamp"]) * fps))
        frames = decoded[path][first:first + int(ep["length"])]
        if len(frames) != int(ep["length"]):
            raise MbabenchError(f"{path}: {len(frames)} frames for episode {ep['episode_index']}, which has {ep['length']}")
        out.append(frames)
    return out


def read_dataset(root: Path | str, wanted: tuple[str, ...] | None = None) -> tuple[dict, list[dict[str, np.ndarray]], list[str]]:
    """A LeRobotDataset folder -> (info, per-episode {feature: (L, *shape)} in frame order, the tasks)."""
    root = Path(root)
    info = read_info(root)
    features = info["features"]
    names = [k for k in features if k not in INDEX_FEATURES and (wanted is None or k in wanted)]
    table = _parquet(root / "data")
    frame_order = np.argsort(_to_numpy(table["index"], (1,)), kind="stable")
    ep_of_frame = _to_numpy(table["episode_index"], (1,))[frame_order]
    episodes = sorted(_parquet(root / "meta" / "episodes").to_pylist(), key=lambda e: e["episode_index"])
    columns = {}
    for name in names:
        if features[name].get("dtype") in ("video", "image"):
            continue
        if name not in table.column_names:
            raise MbabenchError(f"{root}: info.json lists feature {name}, but the data files have no such column")
        columns[name] = _to_numpy(table[name], tuple(features[name]["shape"]))[frame_order]
    out = [{name: arr[ep_of_frame == ep["episode_index"]] for name, arr in columns.items()} for ep in episodes]
    for name in names:
        if features[name].get("dtype") == "video":
            for frames, ep in zip(_video_frames(root, info, name, episodes, float(info["fps"])), out):
                ep[name] = frames
        elif features[name].get("dtype") == "image":
            raise MbabenchError(f"{root}: {name} is stored as PNG frames; this reader reads video features only")
    tasks = sorted({t for e in episodes for t in (e.get("tasks") or [])})
    return info, out, tasks


def needed_features(policies: list[str]) -> list[str]:
    """The features a store must carry for `policies` (dp, dp3, dp_mba, dp3_mba)."""
    need = ["action", "observation.state"]
    for policy in policies:
        if policy not in ("dp", "dp_mba", "dp3", "dp3_mba"):
            raise MbabenchError(f"unknown policy {policy!r}; valid: dp, dp_mba, dp3, dp3_mba")
        base, _, mba = policy.partition("_")
        need += [*NEEDS.get(base, ()), *(NEEDS["mba"] if mba else ())]
    return list(dict.fromkeys(need))


def check_features(root: Path, features: dict, policies: list[str]) -> None:
    """Refuse a dataset that lacks a feature one of `policies` needs, naming it."""
    for name in needed_features(policies):
        if name not in features:
            who = [p for p in policies if name in needed_features([p])]
            raise MbabenchError(f"{root}: has no feature {name}, which {', '.join(who)} needs "
                                f"(it has {', '.join(k for k in features if k not in INDEX_FEATURES)})")


def _check_shapes(root: Path, spec, episode: dict[str, np.ndarray]) -> None:
    expect = {"action": (spec.action_dim,), "observation.state": (spec.agent_pos_dim,),
              VIDEO_KEY: (spec.image_size, spec.image_size, 3), "observation.object_pose": (7,)}
    for name, shape in expect.items():
        if name in episode and episode[name].shape[1:] != shape:
            raise MbabenchError(f"{root}: {name} has shape {episode[name].shape[1:]}, {spec.id} needs {shape}")
    pc = episode.get("observation.point_cloud")
    if pc is not None and (pc.ndim != 3 or pc.shape[1] != spec.num_points or pc.shape[2] not in (3, 6)):
        raise MbabenchError(f"{root}: observation.point_cloud has shape {pc.shape[1:]}, {spec.id} needs "
                            f"({spec.num_points}, 6) or ({spec.num_points}, 3)")


def import_dataset(root: Path | str, task_id: str, out: Path | str, policies: list[str]) -> Path:
    """A LeRobotDataset -> the demo store of `task_id` under `out`, with what `policies` need (refused otherwise)."""
    from mbabench.tasks import get_task

    root = Path(root)
    spec = get_task(task_id)
    needed_features(policies)  # an unknown policy name is refused before the dataset is read
    info = read_info(root)
    ours = info.get("mbabench")
    if ours is not None and not isinstance(ours, dict):
        raise MbabenchError(f"{root}: meta/info.json's `mbabench` section is not a mapping")
    declared = (ours or {}).get("task")
    if declared is not None and declared != task_id:  # an export names its task; a foreign dataset takes --task
        raise MbabenchError(f"{root}: holds demos of {declared}, not {task_id} (give --task {declared})")
    check_features(root, info["features"], policies)
    keep = tuple(k for k in info["features"] if zarr_key(k) is not None)
    try:  # a file-format reader: a damaged field shows as any of these, deep in numpy or pyarrow
        _, episodes, tasks = read_dataset(root, wanted=keep)
    except (KeyError, ValueError, TypeError, AttributeError, IndexError) as e:
        raise MbabenchError(f"{root}: a damaged or unsupported LeRobot dataset ({type(e).__name__}: "
                            f"{str(e).splitlines()[0] if str(e) else ''})") from None
    if not episodes:
        raise MbabenchError(f"{root}: the dataset has no episodes")
    store_eps = []
    for ep in episodes:
        _check_shapes(root, spec, ep)
        arrays = {zarr_key(k): v for k, v in ep.items()}
        if "img" in arrays:
            arrays["img"] = arrays["img"].astype(np.uint8)
        store_eps.append({k: (v if k == "img" else v.astype(np.float32)) for k, v in arrays.items()})
    source = (ours or {}).get("source_attrs") or {}
    attrs = {"task": task_id, "imported_from": f"LeRobotDataset {info['codebase_version']}",
             "lerobot_tasks": tasks, **{k: v for k, v in (source.items() if isinstance(source, dict) else ())
                                        if k not in ("task", "num_episodes", "num_steps")}}
    return write_store(store_path(out, task_id), store_eps, attrs)


def export_tasks(task_ids: list[str], demos: Path | str, out: Path | str, fps: int = DEFAULT_FPS,
                 force: bool = False) -> list[Path]:
    """Each task's demo store under `demos` as the dataset `out/<suite>/<task>` (an existing one only with `force`)."""
    from mbabench.demos.store import is_complete

    targets = [(t, store_path(demos, t), Path(out) / t) for t in task_ids]
    for task_id, src, dst in targets:  # every refusal before anything is written
        if not is_complete(src):
            raise MbabenchError(f"{src}: no complete demo store for {task_id} "
                                f"(generate it with `mbabench generate-demos --tasks {task_id} --out {demos}`)")
        if dst.exists() and not force:
            raise MbabenchError(f"{dst} exists: pass --force to write it again")
    return [export_store(src, dst, task_id, fps=fps) for task_id, src, dst in targets]


def import_into(root: Path | str, task_id: str, out: Path | str, policies: list[str], force: bool = False) -> Path:
    """`import_dataset`, refusing to replace a complete store unless `force`."""
    from mbabench.demos.store import is_complete

    target = store_path(out, task_id)
    if is_complete(target) and not force:
        raise MbabenchError(f"{target} is a complete demo store: pass --force to replace it")
    return import_dataset(root, task_id, out, policies)
