"""DexArt (laptop, faucet, toilet, bucket) on SAPIEN 3 with the Allegro hand and procedural objects.

`make_env` and `keep_demo` are the suite contract of `mbabench.suites.base`. SAPIEN and mani_skill
are imported only when an env is built.
"""

from __future__ import annotations

import os
from pathlib import Path

from mbabench.tasks import TaskSpec

from .scene import PROTOCOLS  # the suite contract's list (scene.py needs no SAPIEN)

# Demos are made, and experts scored for them (eval-expert), in DP3's fork of DexArt: its relaxed
# success thresholds and the bucket's early stop (docs/protocol.md#dexart-in-dp3s-fork). PPO trains upstream.
DEMO_PROTOCOL = "dp3"

# Demo generation gives up after this many attempts per demo (mbabench.demos.generate's default is
# 20): DexArt episodes are long (250 steps; the bucket's 100) and slow to simulate, so a store is given
# up on sooner; an expert below ~25% success may then fall short of its episodes.
MAX_ATTEMPTS_PER_DEMO = 5


def use_local_lavapipe() -> None:
    """Point Vulkan at the lavapipe that scripts/install-vulkan.sh unpacks, if the user set nothing.

    SAPIEN cannot render with Debian 12's own lavapipe (docs/platform.md#sapien-on-cpu). On NVIDIA machines, or
    when VK_ICD_FILENAMES is already set, this does nothing.
    """
    if os.environ.get("VK_ICD_FILENAMES") or Path("/proc/driver/nvidia").exists():
        return
    icd = Path(os.environ.get("MBABENCH_VULKAN_DIR", Path.home() / ".cache" / "mbabench-vulkan")) / "lvp_icd_local.json"
    if icd.exists():
        os.environ["VK_ICD_FILENAMES"] = str(icd)


def make_env(spec: TaskSpec, seed: int | None = None, *, num_points: int | None = None, image_size: int | None = None,
             render: bool = True, protocol: str = "mbabench", split: str = "seen"):
    """A DexArt env (see `mbabench.suites.dexart.env`); `render=False` needs no Vulkan at all."""
    if render:
        use_local_lavapipe()
    from .env import DexArtEnv

    return DexArtEnv(spec, seed, num_points=num_points, image_size=image_size, render=render, protocol=protocol, split=split)


def keep_demo(step_infos: list[dict]) -> bool:
    """DP3 keeps a DexArt episode when `is_eval_done` held at any step (docs/dexart.md#how-dp3-made-its-demos)."""
    return any(bool(info.get("success")) for info in step_infos)


def store_attrs(spec: TaskSpec) -> dict:
    """Extra demo-store attributes: which object instances (procedural or original) the demos used."""
    from . import objects

    source = "partnet-mobility" if os.environ.get(objects.ASSETS_ENV) else "procedural"
    return {"dexart_objects": source, "dexart_instances": [i.name for i in objects.instances(spec.name, "seen")]}
