"""VRL3's side of the Adroit env: pixels, episodes, VRL3's evaluation, and demos rendered into replay episodes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.experts.vrl3.agent import VRL3Agent
from mbabench.experts.vrl3.config import SUCCESS_SUBSTEPS
from mbabench.tasks import TaskSpec


def _pixels(obs: dict) -> np.ndarray:
    """(84, 84, 3) uint8 -> (3, 84, 84), VRL3's channels-first frame (frame stack 1)."""
    return np.ascontiguousarray(obs[C.IMAGE].transpose(2, 0, 1))


def _make_env(spec: TaskSpec, **kwargs):
    from mbabench.suites.adroit import make_env

    return make_env(spec, point_cloud=False, **kwargs)  # VRL3 sees pixels + hand joints only


def run_episode(env, agent: VRL3Agent, seed: int, std: float | None) -> tuple[dict[str, np.ndarray], float, int]:
    """Roll one episode; returns the replay episode, the (rescaled) return and raw goal sub-steps."""
    obs, _ = env.reset(seed=seed)
    images, sensors, actions, rewards, discounts = [_pixels(obs)], [obs[C.AGENT_POS]], [], [], []
    ret, goal = 0.0, 0
    done = False
    while not done:
        a = agent.act(images[-1], sensors[-1], std=std)
        obs, r, terminated, truncated, info = env.step(a)
        images.append(_pixels(obs))
        sensors.append(obs[C.AGENT_POS])
        actions.append(a)
        rewards.append(r)
        discounts.append(0.0 if terminated else 1.0)  # time-limit ends keep discount 1 (docs/vrl3.md#the-wrapper-per-agent-step)
        ret += r
        goal += info["goal_achieved_substeps"]
        done = terminated or truncated
    ep = {"image": np.stack(images), "sensor": np.stack(sensors).astype(np.float32),
          "action": np.stack(actions).astype(np.float32), "reward": np.asarray(rewards, np.float32),
          "discount": np.asarray(discounts, np.float32)}
    return ep, ret, goal


def evaluate(env, agent: VRL3Agent, spec: TaskSpec, episodes: int, seed: int) -> dict[str, float]:
    """VRL3's eval: deterministic actions; success when goal sub-steps > 25 (door, hammer) / > 20 (pen)."""
    rets, successes = [], []
    for k in range(episodes):
        _, ret, goal = run_episode(env, agent, seed=seed + k, std=None)
        rets.append(ret)
        successes.append(goal > SUCCESS_SUBSTEPS[spec.name])
    return {"return": float(np.mean(rets)), "success_rate": float(np.mean(successes))}


def load_demo_paths(path: Path, spec: TaskSpec) -> list[dict]:
    """DAPG-style demos from an `.npz`: for path k, `actions_k` (T, A), `qpos_k`, `qvel_k` and the task's
    extra init-state key (`board_pos_k` hammer, `door_body_pos_k` door, `desired_orien_k` pen).
    (DAPG ships them as a pickle; convert once with numpy so nothing is unpickled here.)"""
    extra = {"hammer": "board_pos", "door": "door_body_pos", "pen": "desired_orien"}[spec.name]
    try:
        data = np.load(path, allow_pickle=False)  # an object array (a pickle) is refused, never unpickled
    except (OSError, ValueError, EOFError) as e:  # EOFError: an empty or cut file
        raise MbabenchError(f"{path}: not a readable .npz of demos ({e})") from None
    paths, k = [], 0
    while f"actions_{k}" in data:
        try:
            actions = np.asarray(data[f"actions_{k}"], np.float32)
            init = {key: np.asarray(data[f"{key}_{k}"], np.float64) for key in ("qpos", "qvel", extra)}
            paths.append({"actions": actions, "init_state_dict": init})
        except KeyError as e:
            raise MbabenchError(f"{path}: demo {k} lacks {e.args[0]}") from None
        except ValueError as e:  # "Object arrays cannot be loaded when allow_pickle=False", a wrong dtype
            raise MbabenchError(f"{path}: demo {k} is not plain numbers ({str(e).splitlines()[0]})") from None
        k += 1
    if not paths:
        raise MbabenchError(f"{path}: no demos (expected arrays actions_0, qpos_0, qvel_0, {extra}_0, ...)")
    return paths


def replay_store_demos(spec: TaskSpec, demos: list[dict]) -> list[dict[str, np.ndarray]]:
    """Store demos into replay episodes: reset with the demo's seed and replay its actions at the task's
    own action repeat (MuJoCo is deterministic, so images, rewards and terminals are the recorded ones)."""
    env = _make_env(spec)
    out = []
    try:
        for demo in demos:
            obs, _ = env.reset(seed=demo["seed"])
            ep = {"image": [_pixels(obs)], "sensor": [obs[C.AGENT_POS]], "action": [], "reward": [], "discount": []}
            for a in demo["actions"]:
                obs, r, terminated, truncated, _ = env.step(np.asarray(a, np.float32))
                ep["image"].append(_pixels(obs))
                ep["sensor"].append(obs[C.AGENT_POS])
                ep["action"].append(np.asarray(a, np.float32))
                ep["reward"].append(r)
                ep["discount"].append(0.0 if terminated else 1.0)
                if terminated or truncated:
                    break
            out.append({k: np.asarray(v, dtype=np.uint8 if k == "image" else np.float32) for k, v in ep.items()})
    finally:
        env.close()
    return out


def demo_episodes(demos: Path | list[dict], spec: TaskSpec, seed: int) -> list[dict[str, np.ndarray]]:
    """Replay episodes from `--demos`: DAPG-style paths (an `.npz`), or the episodes of an mbabench demo
    store as `demos.store.episode_actions` lists them (the CLI reads the store: experts never import demos)."""
    if isinstance(demos, list):
        return replay_store_demos(spec, demos)
    return replay_demos(spec, load_demo_paths(Path(demos), spec), seed)


def replay_demos(spec: TaskSpec, paths: list[dict], seed: int) -> list[dict[str, np.ndarray]]:
    """Render demos into replay episodes as VRL3 does: action repeat 1, reset to the demo's initial state (docs/vrl3.md#human-demos)."""
    demo_spec = dataclasses.replace(spec, action_repeat=1, episode_length=10**9)
    env = _make_env(demo_spec)
    out = []
    try:
        for p in paths:
            obs, _ = env.reset(seed=seed, options={"initial_state_dict": p["init_state_dict"]})
            ep = {"image": [_pixels(obs)], "sensor": [obs[C.AGENT_POS]], "action": [], "reward": [], "discount": []}
            for a in np.clip(p["actions"], -1, 1):
                obs, r, terminated, _, _ = env.step(a.astype(np.float32))
                ep["image"].append(_pixels(obs))
                ep["sensor"].append(obs[C.AGENT_POS])
                ep["action"].append(a.astype(np.float32))
                ep["reward"].append(r)
                ep["discount"].append(0.0 if terminated else 1.0)
                if terminated:
                    break
            out.append({k: np.asarray(v, dtype=np.uint8 if k == "image" else np.float32) for k, v in ep.items()})
    finally:
        env.close()
    return out
