"""The four registered policies: shapes, overfitting, the MBA cascade and its object head."""

import dataclasses

import numpy as np
import pytest
import torch

from mbabench import constants as C
from mbabench.policies import POLICIES, build_policy
from mbabench.policies.mba import MotionBeforeAction
from mbabench.profiles import resolve_profile

B, T, A, S, N = 8, 16, 4, 9, 32


def fixed_batch(seed=0):
    g = torch.Generator().manual_seed(seed)
    return {C.POINT_CLOUD: torch.randn(B, 2, N, 3, generator=g), C.IMAGE: torch.rand(B, 2, 3, 32, 32, generator=g),
            C.AGENT_POS: torch.randn(B, 2, S, generator=g), C.ACTION: torch.rand(B, T, A, generator=g) * 2 - 1,
            C.OBJECT_MOTION: torch.rand(B, T, 9, generator=g) * 2 - 1}


def unit_fit():
    lo_hi = lambda d: np.stack([-np.ones(d), np.ones(d)]).astype(np.float32)  # noqa: E731
    return {C.ACTION: lo_hi(A), C.AGENT_POS: lo_hi(S), C.POINT_CLOUD: lo_hi(3), C.OBJECT_MOTION: lo_hi(9)}


def make(pid, **overrides):
    torch.manual_seed(0)
    policy = build_policy(pid, A, S, resolve_profile("smoke", overrides))
    policy.fit_normalizer(unit_fit())
    return policy


def test_registry_has_the_four_policies_and_mba_is_a_wrapper():
    assert set(POLICIES) == {"dp", "dp_mba", "dp3", "dp3_mba"}
    assert isinstance(make("dp_mba"), MotionBeforeAction) and isinstance(make("dp3_mba"), MotionBeforeAction)


@pytest.mark.parametrize("pid", list(POLICIES))
def test_forward_backward_shapes(pid):
    policy = make(pid)
    losses = policy.compute_loss(fixed_batch())
    assert losses["loss"].ndim == 0 and torch.isfinite(losses["loss"])
    losses["loss"].backward()
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert all(g is not None for g in grads), "every parameter gets a gradient"
    if pid.endswith("_mba"):
        assert set(losses) == {"loss", "loss_action", "loss_object"}
    policy.eval()
    out = policy.predict_action(fixed_batch(), torch.Generator().manual_seed(0))
    assert out["action"].shape == (B, 8, A) and out["action_pred"].shape == (B, T, A)
    if pid.endswith("_mba"):
        assert out["object_motion"].shape == (B, T, 9)


def fixed_noise_loss(policy, batch):
    """The loss under fixed diffusion noise/timesteps, so before and after are comparable."""
    torch.manual_seed(123)
    with torch.no_grad():
        return float(np.mean([policy.compute_loss(batch)["loss"].item() for _ in range(4)]))


# the point-cloud policies' runs are rerun under other CPU kernels (make test-portable); DP's take ~1 min there
@pytest.mark.parametrize("pid", [pytest.param(p, marks=pytest.mark.numerics) if p.startswith("dp3") else p for p in POLICIES])
def test_overfits_a_fixed_batch(pid):
    policy = make(pid, **{"dp.crop_size": "16", "dp.image_size": "16"})  # no random crop: a truly fixed batch; small = fast
    batch = fixed_batch()
    before = fixed_noise_loss(policy, batch)
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    torch.manual_seed(1)
    eps = not pid.startswith("dp3")
    for _ in range(300 if eps else 150):
        loss = policy.compute_loss(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = fixed_noise_loss(policy, batch)
    # x0 (`sample`, DP3) targets are memorised fast; epsilon (DP) targets need many more steps to
    # memorise at small t, so DP gets more steps and a smaller (still large) factor.
    factor = 3 if eps else 5
    assert after < before / factor, f"{pid}: loss {before:.3f} -> {after:.3f}"


def test_object_head_beats_a_constant_baseline():
    """Motion that depends on the observation: the trained object head must track it."""
    policy = make("dp3_mba")
    g = torch.Generator().manual_seed(0)
    n = 64
    offset = torch.rand(n, 1, 1, generator=g) * 2 - 1  # per-sample target level, visible in agent_pos
    batch = {C.POINT_CLOUD: torch.randn(n, 2, N, 3, generator=g), C.AGENT_POS: offset.expand(n, 2, S).clone(),
             C.ACTION: torch.zeros(n, T, A), C.OBJECT_MOTION: (offset * torch.linspace(0.2, 1, T)[None, :, None]).expand(n, T, 9).clone()}
    opt = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    torch.manual_seed(0)
    for _ in range(250):
        loss = policy.compute_loss(batch)["loss_object"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.eval()
    pred = policy.predict_action(batch, torch.Generator().manual_seed(0))["object_motion"]
    gt = batch[C.OBJECT_MOTION]
    model_err = ((pred - gt) ** 2).mean().item()
    constant_err = ((gt.mean(dim=0, keepdim=True) - gt) ** 2).mean().item()
    assert model_err < constant_err / 3, (model_err, constant_err)


@pytest.mark.parametrize("fusion", ["paper", "official"])
def test_cascade_order_and_motion_conditioning(fusion):
    policy = make("dp3_mba", **{"mba.fusion": fusion}).eval()
    calls = []
    orig_obj, orig_act = policy.object_head.sample, policy.host.action_head.sample
    policy.object_head.sample = lambda *a, **k: (calls.append("object"), orig_obj(*a, **k))[1]
    policy.host.action_head.sample = lambda *a, **k: (calls.append("action"), orig_act(*a, **k))[1]
    encodes = []
    orig_encode = policy.host.encode
    policy.host.encode = lambda *a, **k: (encodes.append(1), orig_encode(*a, **k))[1]
    policy.predict_action(fixed_batch())
    assert calls == ["object", "action"] and len(encodes) == 1, "sample motion, then actions, encoding once"
    feat = orig_encode(fixed_batch())
    m1 = torch.zeros(B, T, 9)
    m2 = torch.ones(B, T, 9)
    a1 = policy.sample_actions(feat, m1, torch.Generator().manual_seed(0))["action"]
    a1_again = policy.sample_actions(feat, m1, torch.Generator().manual_seed(0))["action"]
    a2 = policy.sample_actions(feat, m2, torch.Generator().manual_seed(0))["action"]
    assert torch.equal(a1, a1_again)
    assert not torch.allclose(a1, a2), "the actions depend on the motion"


def test_mba_training_conditions_on_sampled_motion_unless_teacher_forced():
    for tf, expect_sampling in ((False, True), (True, False)):
        policy = make("dp3_mba", **{"mba.teacher_forcing": str(tf)})
        sampled = []
        orig = policy.object_head.sample
        policy.object_head.sample = lambda *a, **k: (sampled.append(1), orig(*a, **k))[1]
        policy.compute_loss(fixed_batch())
        assert bool(sampled) == expect_sampling


def test_mba_training_chain_takes_train_sampling_steps_else_the_inference_count():
    # smoke: 3 inference steps; the training chain runs the object UNet once per DDIM step
    for steps, expect in ((None, 3), (1, 1), (2, 2)):
        policy = make("dp3_mba", **{"mba.train_sampling_steps": str(steps)})
        calls = []
        policy.object_head.model.register_forward_hook(lambda *a: calls.append(1))
        policy.compute_loss(fixed_batch())
        assert len(calls) == 1 + expect  # the object loss's forward + the chain
        calls.clear()
        with torch.no_grad():
            policy.predict_action({k: v[:, :2] for k, v in fixed_batch().items() if k in policy.obs_keys})
        assert len(calls) == 3  # inference keeps the scheduler's count


def test_fusion_widths():
    paper = make("dp3_mba")
    official = make("dp3_mba", **{"mba.fusion": "official"})
    obs = paper.host.obs_feature_dim
    assert paper.host.action_head.cond_dim == obs + 32
    assert official.host.action_head.cond_dim == obs
    assert paper.fusion[0].in_features == T * 9 and official.fusion[0].in_features == obs + T * 9


def test_normalizer_limits_and_constant_channels():
    from mbabench.policies.normalizer import LinearNormalizer

    n = LinearNormalizer({"x": 3})
    data = np.array([[0.0, 5.0, 2.0], [10.0, 5.0, 4.0]], dtype=np.float32)
    n.fit({"x": data})
    out = n.normalize("x", torch.from_numpy(data))
    assert torch.allclose(out, torch.tensor([[-1.0, 0.0, -1.0], [1.0, 0.0, 1.0]]))
    assert torch.allclose(n.unnormalize("x", out), torch.from_numpy(data))
    state = n.state_dict()
    m = LinearNormalizer({"x": 3})
    m.load_state_dict(state)
    assert torch.equal(m.normalize("x", torch.from_numpy(data)), out)


@pytest.mark.parametrize("mode", ["limits", "raw"])
def test_motion_rotation_normalization(mode):
    """`limits` min-maxes all 9 motion dims (a nearly constant rotation entry is stretched to [-1, 1]);
    `raw` (the released MBA code) leaves the 6D rotation as it is and min-maxes the translation only."""
    policy = build_policy("dp3_mba", A, S, resolve_profile("smoke", {"mba.rotation_normalization": mode}))
    motion = np.zeros((2, 9), np.float32)
    motion[:, :3] = [[0.0, 0.1, 0.2], [0.4, 0.3, 0.6]]
    motion[:, 3:] = [[1.0, 0.0, 0.0, 0.0, 1.0, 0.0], [0.9985, 0.05, 0.02, -0.05, 0.99, 0.1]]
    fit = unit_fit() | {C.OBJECT_MOTION: motion}
    policy.fit_normalizer(fit)
    out = policy.motion_normalizer.normalize(C.OBJECT_MOTION, torch.from_numpy(motion))
    assert torch.allclose(out[:, :3], torch.tensor([[-1.0] * 3, [1.0] * 3]))  # translation: min-max either way
    if mode == "raw":
        assert torch.equal(out[:, 3:], torch.from_numpy(motion[:, 3:]))
    else:
        assert torch.allclose(out[:, 3:], torch.tensor([[1.0, -1, -1, 1, 1, -1], [-1.0, 1, 1, -1, -1, 1]]))
    assert torch.allclose(policy.motion_normalizer.unnormalize(C.OBJECT_MOTION, out), torch.from_numpy(motion), atol=1e-6)


def test_bad_rotation_normalization_is_one_line():
    from mbabench.errors import MbabenchError

    with pytest.raises(MbabenchError, match="mba.rotation_normalization must be one of limits, raw, got 'zscore'"):
        resolve_profile("smoke", {"mba.rotation_normalization": "zscore"})
