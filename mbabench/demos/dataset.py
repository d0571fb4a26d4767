"""DP3-style training windows over a demo store.

A window has `horizon` frames (16) starting at index -pad_before ... L-horizon+pad_after of an
episode, with `pad_before = n_obs_steps - 1` and `pad_after = n_action_steps - 1`; out-of-range
frames repeat the first/last frame, so an episode of length L gives L-7 windows
(docs/protocol.md#data-layout-and-training-windows). Observations are returned for the first `n_obs_steps` frames only (the
policy never encodes the rest); actions and the object motion span the whole window.

Motion alignment (`motion_lead`): the released MBA code predicts the object poses at the frames of
its action window (cur+1 ... cur+T, padded with the episode's last pose; docs/protocol.md#mba).
`action[k]` is executed after observing frame k and leads to frame k+1, so with `motion_lead=1`
(default, `mba.motion_window=future`) `object_motion[k]` is the pose at frame k+1 (clipped to the
episode per frame), the frame `action[k]` produces. Seen from the newest observation t (window frame
To-1 = 1) the targets are t ... t+T-1, the paper's M_{t:t+T_m}; their first entry is the observed
frame that the window's first (never executed) action led to. The released code (one observation,
absolute-pose actions) has all its targets after the observation, i.e. one frame later than ours
relative to it. `motion_lead=0` (`mba.motion_window=observed`, mbabench 0.1.0) gives the pose at the
observation time of `action[k]`, one frame earlier still (its first two entries are observed).
"""

from __future__ import annotations

import copy

from pathlib import Path

import numpy as np
import torch

from mbabench import constants as C
from mbabench.demos.store import DemoStore
from mbabench.errors import MbabenchError
from mbabench.rotations import pose7_to_pose9

VAL_SPLIT_SEED = 42  # DP3's fixed split seed, independent of the training seed


def val_episode_mask(n_episodes: int, val_ratio: float = 0.02, seed: int = VAL_SPLIT_SEED) -> np.ndarray:
    """DP3's split: at least one episode is held out, so 10 demos train on 9."""
    n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1) if n_episodes > 1 else 0
    mask = np.zeros(n_episodes, dtype=bool)
    if n_val > 0:
        rng = np.random.default_rng(seed=seed)
        mask[rng.choice(n_episodes, size=n_val, replace=False)] = True
    return mask


def downsample_mask(mask: np.ndarray, max_n: int | None, seed: int = VAL_SPLIT_SEED) -> np.ndarray:
    """DP3's `max_train_episodes`: keep at most `max_n` of the selected episodes (DexArt: 90 of 98)."""
    if max_n is None or mask.sum() <= max_n:
        return mask
    rng = np.random.default_rng(seed=seed)
    keep = rng.choice(np.flatnonzero(mask), size=max_n, replace=False)
    out = np.zeros_like(mask)
    out[keep] = True
    return out


def window_indices(episode_ends: np.ndarray, episodes: np.ndarray, horizon: int, pad_before: int, pad_after: int,
                   lead: int = 0) -> np.ndarray:
    """(num_windows, horizon) absolute frame indices, padded by repeating the episode's edge frames.

    `lead` shifts every window by that many frames inside its episode (same windows, same count):
    `lead=1` gives the frames the window's actions lead to (MBA's motion targets, module docstring).
    """
    rows = []
    for i in episodes:
        start = 0 if i == 0 else int(episode_ends[i - 1])
        end = int(episode_ends[i])
        length = end - start
        for s in range(-pad_before, length - horizon + pad_after + 1):
            rows.append(start + np.clip(np.arange(s + lead, s + lead + horizon), 0, length - 1))
    if not rows:
        raise MbabenchError(f"no training windows: episodes shorter than the horizon {horizon} minus padding")
    return np.stack(rows).astype(np.int64)


MOTION_LEAD = {"future": 1, "observed": 0}  # mba.motion_window -> motion_lead (module docstring)


def clip_actions(action: np.ndarray, bounds: tuple[float, float] | None) -> np.ndarray:
    """Demo actions clipped to the env's action space `bounds` (low, high), or unchanged for None.

    The env clips every action before executing it (MetaWorld's scripted experts emit z actions up
    to 10 for a [-1, 1] space), so clipping changes no executed action, only what the limits
    normalizer squeezes into [-1, 1].
    """
    if bounds is None:
        return action
    low, high = bounds
    return np.clip(action, low, high).astype(action.dtype, copy=False)


def format_obs(key: str, arr: np.ndarray, use_pc_color: bool = False) -> np.ndarray:
    """One observation key as the policy reads it, for training windows and evaluation alike.

    Point clouds keep xyz (or xyz+rgb), images go (..., H, W, 3) uint8 -> (..., 3, H, W) float in
    [0, 1], imagined robot points keep as many columns as the cloud (xyz; with colour, DP3 takes
    xyz + the first 3 of the 4 one-hot columns); everything is contiguous float32.
    """
    if key in (C.POINT_CLOUD, C.IMAGINED_ROBOT):
        arr = arr[..., : (6 if use_pc_color else 3)]
    elif key == C.IMAGE:
        arr = np.moveaxis(arr, -1, -3).astype(np.float32) / 255.0
    return np.ascontiguousarray(arr, dtype=np.float32)


class DemoDataset(torch.utils.data.Dataset):
    """Windows of one store as torch tensors.

    Each item is a dict:
      `point_cloud` (To, N, 3 or 6) float32, `image` (To, 3, H, W) float32 in [0, 1],
      `agent_pos` (To, S), `imagin_robot` (To, 96, 3) if requested, `action` (T, A),
      `object_motion` (T, 9) if `with_object_motion`.
    """

    def __init__(
        self,
        path: Path | str,
        obs_keys: tuple[str, ...] = (C.POINT_CLOUD, C.AGENT_POS),
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        split: str = "train",
        val_ratio: float = 0.02,
        max_train_episodes: int | None = None,
        with_object_motion: bool = False,
        use_pc_color: bool = False,
        motion_lead: int = 1,
        action_bounds: tuple[float, float] | None = None,
    ):
        if split not in ("train", "val", "all"):
            raise MbabenchError(f"split must be train, val or all, got {split!r}")
        if n_obs_steps > horizon:
            raise MbabenchError(f"n_obs_steps ({n_obs_steps}) cannot exceed horizon ({horizon})")
        zkeys = [C.ZARR_KEY[k] for k in obs_keys] + [C.ZARR_KEY[C.ACTION]]
        if with_object_motion:
            zkeys.append(C.ZARR_KEY[C.OBJECT_POSE])
        try:
            self.store = DemoStore(path, keys=tuple(dict.fromkeys(zkeys)))
        except MbabenchError as e:
            if with_object_motion and "object_pose" in str(e):
                raise MbabenchError(
                    f"{path}: has no data/object_pose, which MBA policies need (DP3's own demos lack it; "
                    "regenerate with `mbabench generate-demos`)"
                ) from None
            raise
        self.obs_keys = tuple(obs_keys)
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.with_object_motion = with_object_motion
        self.use_pc_color = use_pc_color
        self.val_ratio, self.max_train_episodes = val_ratio, max_train_episodes
        self.motion_lead = motion_lead
        if action_bounds is not None:  # once, at load: training targets and the normalizer fit agree
            self.store.arrays[C.ZARR_KEY[C.ACTION]] = clip_actions(self.store.arrays[C.ZARR_KEY[C.ACTION]], action_bounds)
        self._select(split)
        self._check_shapes()
        if with_object_motion:
            pose = self.store.arrays[C.ZARR_KEY[C.OBJECT_POSE]].astype(np.float32)
            if pose.ndim != 2 or pose.shape[1] != 7:
                raise MbabenchError(f"{path}: data/object_pose must be (T, 7) xyz+wxyz, got {pose.shape}")
            self._motion9 = pose7_to_pose9(pose).astype(np.float32)

    def _select(self, split: str) -> None:
        """Set the episodes and windows of `split` (DP3's seeded split of this store)."""
        n = self.store.num_episodes
        val = val_episode_mask(n, self.val_ratio)
        train = downsample_mask(~val, self.max_train_episodes)
        chosen = {"train": train, "val": val, "all": np.ones(n, dtype=bool)}[split]
        self.split = split
        self.episodes = np.flatnonzero(chosen)
        if not len(self.episodes):
            raise MbabenchError(f"{self.store.path}: its {n} episode(s) leave none for the {split} split (one is held "
                                "out for validation): generate at least 2")
        self.indices = window_indices(self.store.episode_ends, self.episodes, self.horizon, self.n_obs_steps - 1,
                                      self.n_action_steps - 1)
        # Row i of `motion_indices` holds the frames whose poses are window i's motion targets.
        self.motion_indices = window_indices(self.store.episode_ends, self.episodes, self.horizon, self.n_obs_steps - 1,
                                             self.n_action_steps - 1, lead=self.motion_lead)

    def split_view(self, split: str) -> "DemoDataset":
        """The same store under another split, without reading it again (the trainer's held-out episode)."""
        if split not in ("train", "val", "all"):
            raise MbabenchError(f"split must be train, val or all, got {split!r}")
        self._tensors()  # converted once, shared with the view
        view = copy.copy(self)
        view._select(split)
        return view

    def _check_shapes(self) -> None:
        a = self.store.arrays
        expect_ndim = {"point_cloud": 3, "img": 4, "state": 2, "action": 2, "imagin_robot": 3}
        for k, nd in expect_ndim.items():
            if k in a and a[k].ndim != nd:
                raise MbabenchError(f"{self.store.path}: data/{k} should have {nd} dims, has shape {a[k].shape}")
        if "point_cloud" in a and a["point_cloud"].shape[-1] not in (3, 6):
            raise MbabenchError(f"{self.store.path}: data/point_cloud last dim must be 3 or 6, got {a['point_cloud'].shape}")
        if "img" in a and a["img"].shape[-1] != 3:
            raise MbabenchError(f"{self.store.path}: data/img must be (T, H, W, 3), got {a['img'].shape}")

    def __len__(self) -> int:
        return len(self.indices)

    # -- full-buffer arrays for fitting normalizers (DP3 fits on every episode, held-out included) --
    def fit_arrays(self) -> dict[str, np.ndarray]:
        """Per-frame arrays keyed like the samples, flattened over everything but the last dim."""
        a = self.store.arrays
        out = {C.ACTION: a["action"].astype(np.float32)}
        if "state" in a:
            out[C.AGENT_POS] = a["state"].astype(np.float32)
        if "point_cloud" in a:
            pc = a["point_cloud"][..., : (6 if self.use_pc_color else 3)]
            out[C.POINT_CLOUD] = pc.reshape(-1, pc.shape[-1]).astype(np.float32)
        if self.with_object_motion:
            out[C.OBJECT_MOTION] = self._motion9
        return out

    def _tensors(self) -> dict[str, torch.Tensor]:
        """The store's arrays as the batches need them, converted once: point clouds cut to xyz (or
        xyz+rgb) float32, states and actions float32, the 9-d motion; images stay uint8 (4x smaller)
        and are converted per batch. Shared by split views (built lazily, on first use)."""
        if getattr(self, "_cache", None) is None:
            a = self.store.arrays
            t: dict[str, torch.Tensor] = {}
            for key in self.obs_keys:
                raw = a[C.ZARR_KEY[key]]
                t[key] = torch.from_numpy(np.ascontiguousarray(raw) if key == C.IMAGE else format_obs(key, raw, self.use_pc_color))
            t[C.ACTION] = torch.from_numpy(np.ascontiguousarray(a["action"], dtype=np.float32))
            if self.with_object_motion:
                t[C.OBJECT_MOTION] = torch.from_numpy(self._motion9)
            self._cache = t
        return self._cache

    @property
    def device(self) -> torch.device:
        return next(iter(self._tensors().values())).device

    def to(self, device: torch.device | str) -> "DemoDataset":
        """Keep the converted store on `device` (CUDA: batches are gathered there, no host copy per step)."""
        self._cache = {k: v.to(device) for k, v in self._tensors().items()}
        return self

    def __getitems__(self, indices) -> dict[str, torch.Tensor]:
        """A whole batch of windows with one gather per key: the same tensors as stacking `self[i]`.

        `torch.utils.data.DataLoader` calls this with a batch of indices (then `collate_fn`, which the
        trainer sets to pass the dict through).
        """
        t = self._tensors()
        device = next(iter(t.values())).device
        rows = np.asarray(indices, dtype=np.int64)
        idx = torch.from_numpy(self.indices[rows]).to(device)  # (B, horizon)
        obs_idx = idx[:, : self.n_obs_steps]
        batch: dict[str, torch.Tensor] = {}
        for key in self.obs_keys:
            x = t[key][obs_idx]
            if key == C.IMAGE:  # (B, To, H, W, 3) uint8 -> (B, To, 3, H, W) float in [0, 1], as format_obs
                x = x.permute(0, 1, 4, 2, 3).float().div_(255.0).contiguous()
            batch[key] = x
        batch[C.ACTION] = t[C.ACTION][idx]
        if self.with_object_motion:
            midx = torch.from_numpy(self.motion_indices[rows]).to(device)
            batch[C.OBJECT_MOTION] = t[C.OBJECT_MOTION][midx]
        return batch

    @staticmethod
    def collate(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The DataLoader's `collate_fn` over `__getitems__` batches: they are already collated."""
        return batch

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        idx = self.indices[i]
        obs_idx = idx[: self.n_obs_steps]
        a = self.store.arrays
        item: dict[str, torch.Tensor] = {}
        for key in self.obs_keys:
            arr = format_obs(key, a[C.ZARR_KEY[key]][obs_idx], self.use_pc_color)
            item[key] = torch.from_numpy(arr)
        item[C.ACTION] = torch.from_numpy(a["action"][idx].astype(np.float32))
        if self.with_object_motion:
            item[C.OBJECT_MOTION] = torch.from_numpy(self._motion9[self.motion_indices[i]])
        return item
