"""What every trainer (policies in `train.py`, the VRL3 and PPO experts) needs to checkpoint and resume.

One home for: saving and restoring every RNG state (so a resumed policy run draws the numbers the
uninterrupted run would have; VRL3 also loses its replay buffer, `VRL3Profile.resume_refill_steps`), dropping log rows written after the checkpoint a run resumes from,
the EMA of a policy's weights (DP3's `EMAModel` settings), and rebuilding a run's EMA policy from its
folder (the `--device` rule is `mbabench.devices`). Checkpoints themselves are plain state dicts
written atomically and loaded with `weights_only=True` (`mbabench.io.torch_save` / `torch_load`).
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.io import read_json, torch_load


def seed_everything(seed: int) -> None:
    """DP3 seeds torch, numpy and python `random` with `training.seed`."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_state(loader: torch.Generator | None = None, numpy_rng: np.random.Generator | None = None) -> dict:
    """Every RNG state as tensors / plain values (loadable with `weights_only=True`).

    The global torch, numpy, python (and CUDA, where present) states, plus the trainer's own
    generators: the DataLoader's shuffling generator (`loader`) and a numpy `Generator` (VRL3's).
    """
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {"keys": torch.from_numpy(np_state[1].astype(np.int64)), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "python": random.getstate(),
    }
    if loader is not None:
        state["loader"] = loader.get_state()
    if numpy_rng is not None:
        state["numpy_generator"] = numpy_rng.bit_generator.state
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict, loader: torch.Generator | None = None, numpy_rng: np.random.Generator | None = None) -> None:
    """Restore what `rng_state` saved (the same generators passed in). Load the checkpoint on the CPU:
    torch refuses RNG states on a GPU."""
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    if "bit_generator" in n:
        # VRL3 checkpoints written before this module held only {"torch", "numpy": its Generator's state}.
        state = {**state, "numpy_generator": n}
    else:
        np.random.set_state(("MT19937", n["keys"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"]))
    if "python" in state:
        version, internal, gauss = state["python"]
        random.setstate((version, tuple(internal), gauss))
    if loader is not None:
        loader.set_state(state["loader"].cpu())
    if numpy_rng is not None:
        numpy_rng.bit_generator.state = state["numpy_generator"]
    if "cuda" in state and torch.cuda.is_available():
        # one state per GPU visible when it was saved: a run checkpointed with 8 visible resumes with 1
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"][: torch.cuda.device_count()]])


def truncate_log(path: Path, column: str, last: int) -> None:
    """Drop the rows of a Parquet log with `column > last`: rows written after the checkpoint a run
    resumes from (before a crash), which the resumed run writes again; a resume never duplicates rows."""
    from mbabench.io import read_parquet, write_parquet

    if not path.exists():
        return
    df = read_parquet(path, "; the log was not cut back to the checkpoint")
    if (df[column] > last).any():
        write_parquet(df[df[column] <= last], path)


def make_ema(policy, profile):
    """DP3's EMA of the policy weights (diffusers `EMAModel` with warmup; `profile.training.ema_*`).

    diffusers bumps its step counter before computing the decay, DP3's own EMAModel after it, so each
    decay here is the one DP3 uses a step later: (1 + step / inv_gamma) ** -power differs by one step
    in thousands, negligible, and the same for every policy."""
    from diffusers.training_utils import EMAModel

    t = profile.training
    return EMAModel(policy.parameters(), decay=t.ema_max_decay, min_decay=0.0, update_after_step=t.ema_update_after_step,
                    use_ema_warmup=True, inv_gamma=t.ema_inv_gamma, power=t.ema_power)


def load_ema_policy(folder: Path, device: torch.device):
    """Rebuild a run's policy from config.json + checkpoint.pt with the EMA weights (for evaluation).

    Returns (policy in eval mode on `device`, config dict, profile, task spec, checkpoint dict).
    """
    from mbabench.policies import build_task_policy
    from mbabench.policies.registry import resolve_recorded
    from mbabench.profiles import profile_from_dict
    from mbabench.tasks import get_task

    config = read_json(folder / C.RUN_CONFIG)
    try:
        resolve_recorded(config["policy"], config.get(C.RUN_PLUGIN))  # a plug-in known by its reference only
        profile = profile_from_dict(config["profile"], source=folder / C.RUN_CONFIG)
        spec, policy_id = get_task(config["task"]), config["policy"]
    except (AttributeError, KeyError, TypeError):
        raise MbabenchError(f"{folder / C.RUN_CONFIG}: not a run configuration (it needs task, policy and profile)") from None
    policy = build_task_policy(policy_id, spec, profile)
    ckpt = torch_load(folder / C.RUN_CHECKPOINT)
    try:
        policy.load_state_dict(ckpt["model"])
        ema = make_ema(policy, profile)
        ema.load_state_dict(ckpt["ema"])
    except (KeyError, RuntimeError, TypeError, ValueError) as e:  # torch lists every mismatched key: keep the first line
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else ""
        raise MbabenchError(f"{folder / C.RUN_CHECKPOINT}: not a checkpoint of this run's {policy_id} policy "
                            f"({type(e).__name__}: {first})") from None
    ema.copy_to(policy.parameters())
    return policy.to(device).eval(), config, profile, spec, ckpt
