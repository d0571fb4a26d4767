"""The evaluation protocol: batched episodes, fixed seeds, DP3's last-2-steps quirk."""

import gymnasium
import numpy as np
import pytest
import torch

import mbabench.evaluate
from mbabench.evaluate import evaluate
from mbabench.profiles import EvalConfig
from mbabench.tasks import get_task


class FlagEnv(gymnasium.Env):
    """Success flag only at env step 3 (inside the first 8-step chunk, not in its last 2 steps)."""

    observation_space = gymnasium.spaces.Dict({"agent_pos": gymnasium.spaces.Box(-1, 1, (9,), np.float32)})
    action_space = gymnasium.spaces.Box(-1, 1, (4,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return {"agent_pos": np.zeros(9, np.float32)}, {}

    def step(self, action):
        self.t += 1
        return {"agent_pos": np.zeros(9, np.float32)}, 1.0, False, self.t >= 16, {"success": self.t == 3}


class ZeroPolicy:
    obs_keys, n_obs_steps, n_action_steps = ("agent_pos",), 2, 8
    calls = 0

    def __init__(self, action_dim: int = 4):
        self.action_dim = action_dim

    def predict_action(self, obs, generator=None):
        ZeroPolicy.calls += 1
        assert obs["agent_pos"].shape == (3, 2, 9)  # all episodes in one batched call
        return {"action": torch.zeros(3, 8, self.action_dim)}


def test_dp3_protocol_inspects_only_the_last_two_steps_of_a_chunk(monkeypatch):
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: FlagEnv())
    spec = get_task("metaworld/drawer-open")
    ZeroPolicy.calls = 0
    ours = evaluate(ZeroPolicy(), spec, EvalConfig(episodes=3))
    assert ours.success_rate == 1.0 and ZeroPolicy.calls == 2  # 16 steps = 2 chunks, one call each
    assert [e["steps"] for e in ours.episodes] == [16, 16, 16] and ours.mean_return == 16.0
    theirs = evaluate(ZeroPolicy(), spec, EvalConfig(episodes=3, protocol="dp3"))
    assert theirs.success_rate == 0.0


class LastStepFlagEnv(FlagEnv):
    """Success flag only at the episode's last step (16): the last inspected pair is (False, True)."""

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {"success": self.t == 16}


@pytest.mark.parametrize("task, protocol, expected", [
    ("adroit/door", "mbabench", 1.0), ("adroit/door", "dp3", 0.5),  # DP3's Adroit runner: mean of the last 2
    ("dexart/laptop", "dp3", 1.0), ("metaworld/drawer-open", "dp3", 1.0)])
def test_scoring_follows_the_rule_of_the_task_and_protocol(monkeypatch, task, protocol, expected):
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: LastStepFlagEnv())
    outcome = evaluate(ZeroPolicy(get_task(task).action_dim), get_task(task), EvalConfig(episodes=3, protocol=protocol))
    assert outcome.success_rate == expected


def test_every_registered_rule_has_a_score_under_both_protocols():
    from mbabench.evaluate import SCORING, success_rule
    from mbabench.profiles import PROTOCOLS
    from mbabench.tasks import all_tasks

    for spec in all_tasks():
        for protocol in PROTOCOLS:
            assert (success_rule(spec, protocol), protocol) in SCORING


def _smoke_dp3():
    from mbabench.policies import build_policy
    from mbabench.profiles import resolve_profile

    torch.manual_seed(0)
    policy = build_policy("dp3", 4, 9, resolve_profile("smoke"))
    lo_hi = lambda d: np.stack([-np.ones(d), np.ones(d)]).astype(np.float32)  # noqa: E731
    policy.fit_normalizer({"action": lo_hi(4), "agent_pos": lo_hi(9), "point_cloud": lo_hi(3)})
    return policy.eval()


def test_fixed_seed_evaluation_is_reproducible_on_the_toy_env(toy_env):
    spec = get_task("metaworld/drawer-open")
    config = EvalConfig(episodes=2, max_steps=16)
    a, b = (evaluate(_smoke_dp3(), spec, config) for _ in range(2))
    assert a.episodes == b.episodes and [e["seed"] for e in a.episodes] == [100_000, 100_001]


def test_fixed_seed_evaluation_is_reproducible_on_metaworld():
    pytest.importorskip("metaworld")
    spec = get_task("metaworld/drawer-open")
    config = EvalConfig(episodes=2, max_steps=16)
    a, b = (evaluate(_smoke_dp3(), spec, config) for _ in range(2))
    assert a.episodes == b.episodes
    assert a.episodes[0]["return"] != a.episodes[1]["return"]  # different seeds, different episodes


class FlagsAtEnv(FlagEnv):
    """The success flag is up at the env steps in `FLAGS` only (16-step episodes)."""

    FLAGS: frozenset = frozenset()

    def step(self, action):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {"success": self.t in self.FLAGS}


class AnyBatchZeroPolicy(ZeroPolicy):
    def predict_action(self, obs, generator=None):
        return {"action": torch.zeros(obs["agent_pos"].shape[0], self.n_action_steps, self.action_dim)}


@pytest.mark.parametrize("task, protocol, flags, expected", [
    ("dexart/laptop", "mbabench", {3}, 0.0),  # end_of_episode: an early success that did not last scores 0
    ("dexart/laptop", "dp3", {3}, 0.0),
    ("adroit/door", "mbabench", {3}, 0.0),
    ("metaworld/drawer-open", "mbabench", {3}, 1.0),  # any_step: it counts
    ("adroit/door", "dp3", {15}, 0.5),  # DP3's Adroit runner: mean of the last 2 flags (True, False)
    ("adroit/door", "dp3", {15, 16}, 1.0),
    ("adroit/door", "mbabench", {15}, 0.0),
])
def test_end_of_episode_and_dp3_adroit_scores(monkeypatch, task, protocol, flags, expected):
    env = type("Env", (FlagsAtEnv,), {"FLAGS": frozenset(flags)})
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: env())
    outcome = evaluate(AnyBatchZeroPolicy(get_task(task).action_dim), get_task(task), EvalConfig(episodes=2, protocol=protocol, max_steps=16))
    assert outcome.success_rate == expected


class SqueezingPolicy(AnyBatchZeroPolicy):
    """A head ending in `.squeeze()`: right for a batch of two, wrong for one episode."""

    def predict_action(self, obs, generator=None):
        return {"action": super().predict_action(obs)["action"].squeeze()}


def test_an_action_chunk_of_the_wrong_shape_is_refused_in_one_line(monkeypatch):
    from mbabench.errors import MbabenchError

    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: FlagEnv())
    spec = get_task("metaworld/drawer-open")
    assert evaluate(SqueezingPolicy(), spec, EvalConfig(episodes=2, max_steps=16)).success_rate == 1.0
    with pytest.raises(MbabenchError, match=r"predict_action's 'action' is \(8, 4\) for 1 episode\(s\), expected \(1, 8, 4\)"):
        evaluate(SqueezingPolicy(), spec, EvalConfig(episodes=1, max_steps=16))


class ThreeObsPolicy(AnyBatchZeroPolicy):
    n_obs_steps = 3


@pytest.mark.parametrize("task, expected", [("metaworld/drawer-open", 1.0), ("adroit/door", 1 / 3)])
def test_the_dp3_protocol_inspects_as_many_steps_as_the_policy_observes(monkeypatch, task, expected):
    """DP3's wrapper returns the last n_obs_steps infos: with 3, the chunk's 3rd-last step counts too
    (flags at step 14 of 16: any_step sees it; Adroit's score is the mean of (True, False, False))."""
    env = type("Env", (FlagsAtEnv,), {"FLAGS": frozenset({14})})
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: env())
    outcome = evaluate(ThreeObsPolicy(get_task(task).action_dim), get_task(task), EvalConfig(episodes=2, protocol="dp3", max_steps=16))
    assert outcome.success_rate == pytest.approx(expected)
    two = evaluate(AnyBatchZeroPolicy(get_task(task).action_dim), get_task(task), EvalConfig(episodes=2, protocol="dp3", max_steps=16))
    assert two.success_rate == 0.0  # the default 2 steps do not reach step 14


class EndsAtStep9Env(FlagsAtEnv):
    """Terminates at env step 9, the first step of the second 8-step chunk (a pen drop, say)."""

    def step(self, action):
        obs, reward, _, _, info = super().step(action)
        return obs, reward, self.t >= 9, False, info


@pytest.mark.parametrize("flags, expected", [
    ({8}, 0.5),  # DP3's deque still holds step 8 when step 9 ends the episode: (True, False)
    ({8, 9}, 1.0),
    ({9}, 0.5),
    ({7}, 0.0),  # two steps back: out of the window
])
def test_dp3_inspects_the_last_two_steps_across_a_chunk_boundary(monkeypatch, flags, expected):
    """DP3's MultiStepWrapper keeps its info deque across chunks (only a reset clears it): an episode
    ending on a chunk's first step is judged on that step and the previous chunk's last one."""
    env = type("Env", (EndsAtStep9Env,), {"FLAGS": frozenset(flags)})
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: env())
    outcome = evaluate(AnyBatchZeroPolicy(get_task("adroit/door").action_dim), get_task("adroit/door"), EvalConfig(episodes=2, protocol="dp3", max_steps=16))
    assert [e["steps"] for e in outcome.episodes] == [9, 9] and outcome.success_rate == expected


@pytest.mark.parametrize("task, protocol, passed", [
    ("dexart/laptop", "dp3", "dp3"),  # DP3's relaxed thresholds and bucket early stop live in the env
    ("adroit/door", "dp3", "dp3"),
    ("metaworld/drawer-open", "dp3", None),  # MetaWorld has no env-side DP3 option
    ("dexart/laptop", "mbabench", None),
])
def test_the_dp3_protocol_reaches_the_envs_that_implement_part_of_it(monkeypatch, task, protocol, passed):
    """`--set eval.protocol=dp3` used to leave DexArt on upstream DexArt's stricter thresholds."""
    built = []
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: built.append(kw) or FlagEnv())
    evaluate(AnyBatchZeroPolicy(get_task(task).action_dim), get_task(task), EvalConfig(episodes=1, protocol=protocol, max_steps=8))
    assert built and built[0].get("protocol") == passed


class CyclingEnv(FlagEnv):
    """Like DexArt's env: an unseeded reset takes the episode index an evaluation handed it."""

    def __init__(self):
        self.episode_index, self.seen = None, []

    def reset(self, seed=None, options=None):
        self.seen.append(self.episode_index)
        self.episode_index = None
        return super().reset(seed=seed, options=options)


@pytest.mark.parametrize("protocol, indices", [("dp3", [0, 1, 2]), ("mbabench", [None, None, None])])
def test_an_unseeded_evaluation_hands_each_env_its_episode_index(monkeypatch, protocol, indices):
    """Under dp3 every fresh env of the batch used to start DexArt's instance cycle at instance 0, so a
    20-episode evaluation saw one object; DP3's one env steps through them episode by episode."""
    built = []
    monkeypatch.setattr(mbabench.evaluate, "make_env", lambda spec, **kw: built.append(CyclingEnv()) or built[-1])
    evaluate(AnyBatchZeroPolicy(get_task("dexart/faucet").action_dim), get_task("dexart/faucet"), EvalConfig(episodes=3, protocol=protocol, max_steps=8))
    assert [e.seen[0] for e in built] == indices
