"""Warm-start the DexArt PPO expert from the scripted expert: behaviour cloning plus a fitted critic.

Why: PPO from scratch on our rebuild learned to lift a laptop lid in 300k steps but never made the
palm-and-two-fingers contact that success needs (DexArt trains for up to 1e8 steps,
docs/dexart.md#ppo-hyperparameters). The privileged scripted expert (`dexart_scripted`) succeeds on most episodes. Cloning its
successful episodes into PPO's Gaussian actor, and regressing the critic on their discounted
returns, gives PPO a starting policy that already succeeds; PPO then fine-tunes it on the env's own
reward. This is a **deviation** from DexArt (PPO from scratch), on by profile
(`PPOProfile.warm_start_episodes`, 0 in `paper`), and recorded in the checkpoint's metadata.

The actor is fitted by maximum likelihood of the scripted actions (SB3's `evaluate_actions`), after
which its state-independent log-std is reset to `warm_start_log_std`: cloning a deterministic
controller drives the std towards zero, which would leave PPO nothing to explore with. The caller
(`ppo._warm_start`) then freezes VecNormalize's statistics: PPO's first rollouts moved them and
undid the cloned policy's successes in one iteration.

Cloning alone fits the scripted actions closely but drifts off its states in closed loop, so
`relabel` then runs DAgger rounds with the scripted expert as the teacher. The success rates of
each stage are in docs/measurements.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.tasks import TaskSpec


@dataclasses.dataclass
class Rollouts:
    """Flat arrays over the kept (successful) episodes, in time order."""

    obs: np.ndarray  # (N, state_dim) raw full_state
    actions: np.ndarray  # (N, 22)
    rewards: np.ndarray  # (N,)
    episode_starts: np.ndarray  # (N,) bool
    attempts: int
    kept: int


def _episode(env, expert, spec: TaskSpec, seed: int, choose=None):
    """One episode on the state-only env with the scripted expert labelling every state.

    `choose(obs, label)` picks the action to execute (default: the label, i.e. the expert drives).
    Returns the states, the expert's labels, the rewards, and whether success fired at any step.
    """
    obs, _ = env.reset(seed=seed)
    expert.reset()
    states, labels, rewards, success = [], [], [], False
    for _ in range(spec.episode_length):
        label = expert.act({C.FULL_STATE: obs})
        states.append(obs)
        labels.append(label)
        action = label if choose is None else np.clip(choose(obs, label), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(reward)
        success |= bool(info.get("success", False))
        if terminated or truncated:
            break
    return states, labels, rewards, success


def collect(spec: TaskSpec, episodes: int, seed: int, protocol: str = "mbabench") -> Rollouts:
    """Roll out the scripted expert on the state-only env until `episodes` successes (or 3x attempts)."""
    from mbabench.experts import dexart_scripted
    from mbabench.experts.dexart_state import state_env

    env = state_env(spec.id, seed, protocol)
    expert = dexart_scripted.load_expert(spec)
    obs_l, act_l, rew_l, start_l = [], [], [], []
    attempts = kept = 0
    try:
        while kept < episodes and attempts < 3 * episodes:
            # Seeds far from the demo seeds (generate-demos) and from PPO's own env seeds.
            ep_obs, ep_act, ep_rew, success = _episode(env, expert, spec, 10_000_000 + seed * 100_000 + attempts)
            attempts += 1
            if success:
                kept += 1
                obs_l += ep_obs
                act_l += ep_act
                rew_l += ep_rew
                start_l += [True] + [False] * (len(ep_obs) - 1)
    finally:
        env.close()
    if kept == 0:
        raise MbabenchError(f"{spec.id}: the scripted expert succeeded in none of {attempts} warm-start episodes")
    return Rollouts(np.asarray(obs_l, np.float32), np.asarray(act_l, np.float32), np.asarray(rew_l, np.float32),
                    np.asarray(start_l), attempts, kept)


def discounted_returns(rewards: np.ndarray, episode_starts: np.ndarray, gamma: float) -> np.ndarray:
    """Monte-Carlo returns within each episode (no bootstrap past its last step)."""
    out = np.zeros_like(rewards, dtype=np.float64)
    running = 0.0
    for i in range(len(rewards) - 1, -1, -1):
        if i + 1 == len(rewards) or episode_starts[i + 1]:
            running = 0.0
        running = rewards[i] + gamma * running
        out[i] = running
    return out


def fit_normalizer(venv, data: Rollouts, gamma: float) -> None:
    """Seed VecNormalize's running statistics with the scripted rollouts, as if PPO had seen them."""
    venv.obs_rms.update(data.obs.astype(np.float64))
    # VecNormalize scales rewards by the std of its running discounted return (ret = ret * γ + r).
    running, rets = 0.0, []
    for r, start in zip(data.rewards, data.episode_starts):
        running = r + gamma * (0.0 if start else running)
        rets.append(running)
    venv.ret_rms.update(np.asarray(rets, np.float64))


def _fit(model, obs: np.ndarray, actions: np.ndarray, returns: np.ndarray | None, epochs: int, batch_size: int,
         lr: float, seed: int) -> tuple[float, float]:
    """Maximum likelihood of `actions` (and, given `returns`, MSE of the critic); (action MSE, value MSE)."""
    import torch

    policy = model.policy
    device = policy.device
    obs_t = torch.as_tensor(obs, dtype=torch.float32, device=device)
    act_t = torch.as_tensor(actions, dtype=torch.float32, device=device)
    ret_t = None if returns is None else torch.as_tensor(returns, dtype=torch.float32, device=device)
    optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    policy.set_training_mode(True)
    for _ in range(epochs):
        for idx in torch.randperm(len(obs_t), generator=gen).split(batch_size):
            values, log_prob, _ = policy.evaluate_actions(obs_t[idx], act_t[idx])
            loss = -log_prob.mean()
            if ret_t is not None:
                loss = loss + torch.nn.functional.mse_loss(values.flatten(), ret_t[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    policy.set_training_mode(False)
    with torch.no_grad():
        mean = policy.get_distribution(obs_t).distribution.mean
        action_mse = float(torch.mean((mean.clamp(-1, 1) - act_t) ** 2))
        value_mse = float("nan") if ret_t is None else float(torch.mean((policy.predict_values(obs_t).flatten() - ret_t) ** 2))
    return action_mse, value_mse


def clone(model, data: Rollouts, venv=None, epochs: int = 30, batch_size: int = 256, lr: float = 1e-3,
          log_std: float = -1.5, seed: int = 0) -> dict:
    """Fit the actor (NLL of the scripted actions) and the critic (MSE to MC returns) in place."""
    obs, rewards = data.obs, data.rewards
    if venv is not None:  # what the policy will see and be rewarded with under VecNormalize
        obs = venv.normalize_obs(obs)
        rewards = venv.normalize_reward(rewards)
    returns = discounted_returns(rewards, data.episode_starts, model.gamma)
    action_mse, value_mse = _fit(model, obs, data.actions, returns, epochs, batch_size, lr, seed)
    _set_log_std(model, log_std)
    return {"episodes": data.kept, "attempts": data.attempts, "samples": len(obs), "action_mse": action_mse,
            "value_mse": value_mse, "log_std": log_std}


def _set_log_std(model, value: float) -> None:
    import torch

    with torch.no_grad():
        model.policy.log_std.fill_(value)


def relabel(model, data: Rollouts, spec: TaskSpec, venv=None, rounds: int = 3, episodes: int = 20, epochs: int = 30,
            batch_size: int = 256, lr: float = 1e-3, log_std: float = -1.5, seed: int = 0) -> list[dict]:
    """DAgger (Ross et al., 2011) with the scripted expert as the teacher, after `clone`.

    Round k rolls out a mixture (the scripted action with probability 0.5**k, else the clone's
    deterministic one) while the scripted expert runs in its shadow on the same states and labels
    every step with its own action; the actor is then refitted on all labels so far. The cloned
    actor alone drifts off the scripted expert's states in closed loop (toilet: 0/20), and these
    labels teach it the way back. The critic keeps its fit to the scripted returns.
    """
    from mbabench.experts import dexart_scripted
    from mbabench.experts.dexart_state import state_env

    def normalize(obs):
        return venv.normalize_obs(obs) if venv is not None else obs

    env = state_env(spec.id, seed)
    expert = dexart_scripted.load_expert(spec)
    rng = np.random.default_rng(seed)
    all_obs, all_act = [data.obs], [data.actions]
    stats = []
    try:
        for k in range(1, rounds + 1):
            beta = 0.5**k

            def choose(obs, label):  # the scripted action with probability beta, else the clone's
                if rng.random() < beta:
                    return label
                return model.predict(normalize(obs[None].astype(np.float32)), deterministic=True)[0][0]

            new_obs, new_act, successes = [], [], 0
            for ep in range(episodes):
                states, labels, _, success = _episode(env, expert, spec, 20_000_000 + seed * 100_000 + 1000 * k + ep,
                                                      choose)
                new_obs += states
                new_act += labels
                successes += success
            all_obs.append(np.asarray(new_obs, np.float32))
            all_act.append(np.asarray(new_act, np.float32))
            obs_cat = np.concatenate(all_obs)
            action_mse, _ = _fit(model, normalize(obs_cat), np.concatenate(all_act), None, epochs, batch_size, lr,
                                 seed + k)
            stats.append({"round": k, "beta": beta, "samples": len(obs_cat), "action_mse": action_mse,
                          "mixture_success": successes / episodes})
    finally:
        env.close()
    _set_log_std(model, log_std)
    return stats
