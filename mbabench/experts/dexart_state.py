"""The DexArt env as its PPO expert sees it: no rendering, observation = the privileged `full_state`.

PPO trains on it (`ppo`) and the warm start rolls the scripted expert out in it (`ppo_warmstart`);
it lives here so that neither of those imports the other's internals.
"""

from __future__ import annotations

from mbabench import constants as C


def state_env(task_id: str, seed: int, protocol: str = "mbabench"):
    """One env of `task_id`, reset with `seed`: no rendering, observation = `full_state` (a Box).

    Module-level and named by task id, so SB3's SubprocVecEnv can pickle a partial of it.
    """
    import gymnasium as gym

    from mbabench.suites.dexart import make_env
    from mbabench.tasks import get_task

    class FullState(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.observation_space = env.observation_space[C.FULL_STATE]

        def observation(self, obs):
            return obs[C.FULL_STATE]

    env = FullState(make_env(get_task(task_id), seed=seed, render=False, protocol=protocol))
    env.reset(seed=seed)
    return env
