"""The fast path (critical-point PointNet backward, in-place no-grad MLP, channels-last bf16 images)
against the plain float32 eager reference on the same weights, and bf16 against fp32.

Tolerances: fast vs plain fp32, outputs within 1e-5 and gradients within 1e-4 (relative to the
largest entry; only the summation order differs); bf16 vs fp32 losses within 5% (bfloat16 keeps 8
mantissa bits; the normalizers, scheduler and loss reduction stay fp32).
"""

import copy

import pytest
import torch

from mbabench.bench.policy import _fit_arrays, synthetic_batch
from mbabench.policies import build_policy
from mbabench.policies.encoders import PointNetEncoderXYZ, set_fast_path
from mbabench.precision import autocast, bf16_supported, resolve_precision
from mbabench.profiles import resolve_profile
from mbabench.tasks import get_task

SPEC = get_task("metaworld/hammer")


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).detach().abs().max() / b.detach().abs().max().clamp_min(1e-12))


@pytest.mark.numerics
def test_pointnet_fast_equals_plain():
    torch.manual_seed(0)
    fast = PointNetEncoderXYZ(3, 64)
    plain = set_fast_path(copy.deepcopy(fast), False)
    x = torch.randn(6, 128, 3)
    y_fast, y_plain = fast(x), plain(x)
    assert _rel(y_fast, y_plain) < 1e-5
    g_fast = torch.autograd.grad(y_fast.square().sum(), list(fast.parameters()))
    g_plain = torch.autograd.grad(y_plain.square().sum(), list(plain.parameters()))
    for a, b in zip(g_fast, g_plain):
        assert _rel(a, b) < 1e-4
    with torch.no_grad():  # inference takes the no-grad branch
        assert _rel(fast(x), plain(x)) < 1e-5


def _pair(pid: str):
    profile = resolve_profile("smoke", {"dp.image_size": "40", "dp.crop_size": "36"})
    torch.manual_seed(0)
    fast = build_policy(pid, SPEC.action_dim, SPEC.agent_pos_dim, profile)
    fast.fit_normalizer(_fit_arrays(SPEC))
    plain = set_fast_path(copy.deepcopy(fast), False)
    return fast, plain


# DP's fast path only changes the image layout under autocast (below), so in fp32 it is the plain path.
@pytest.mark.numerics
@pytest.mark.parametrize("pid", ["dp3", "dp3_mba"])
def test_policy_fast_equals_plain_fp32(pid):
    fast, plain = _pair(pid)
    batch = synthetic_batch(SPEC, 4, 16, 2, "cpu")
    batch["image"] = batch["image"][..., :40, :40]
    losses, grads = [], []
    for m in (fast, plain):
        torch.manual_seed(1)
        loss = m.compute_loss(batch)["loss"]
        losses.append(loss)
        grads.append(torch.autograd.grad(loss, [p for p in m.parameters() if p.requires_grad], allow_unused=True))
    assert _rel(losses[0], losses[1]) < 1e-5
    for a, b in zip(*grads):
        if a is not None:
            assert _rel(a, b) < 1e-4
    fast.eval(), plain.eval()
    outs = []
    for m in (fast, plain):
        g = torch.Generator().manual_seed(0)
        outs.append(m.predict_action(synthetic_batch(SPEC, 2, 16, 2, "cpu") | {"image": batch["image"][:2]}, g)["action"])
    assert _rel(outs[0], outs[1]) < 1e-4


@pytest.mark.numerics
@pytest.mark.skipif(not bf16_supported(torch.device("cpu")), reason="this CPU has no native bfloat16")
@pytest.mark.parametrize("pid", ["dp3", "dp"])
def test_bf16_loss_close_to_fp32(pid):
    fast, _ = _pair(pid)
    batch = synthetic_batch(SPEC, 4, 16, 2, "cpu")
    batch["image"] = batch["image"][..., :40, :40]
    losses = []
    for precision in ("fp32", "bf16"):
        torch.manual_seed(1)
        with autocast("cpu", precision):
            out = fast.compute_loss(batch)
        assert out["loss"].dtype == torch.float32  # the loss is reduced in fp32
        losses.append(float(out["loss"].detach()))
    assert abs(losses[1] - losses[0]) / losses[0] < 0.05


@pytest.mark.skipif(not bf16_supported(torch.device("cpu")), reason="this CPU has no native bfloat16")
def test_dp_fast_path_feeds_channels_last_bf16_images_with_the_plain_loss():
    """DP's fast path: under bf16 autocast the images go to the ResNet channels-last (oneDNN's fast
    layout), the plain path keeps NCHW; the loss is the same up to bf16 rounding."""
    fast, plain = _pair("dp")
    batch = synthetic_batch(SPEC, 4, 16, 2, "cpu")
    batch["image"] = batch["image"][..., :40, :40]
    losses, layouts = [], []
    for m in (fast, plain):
        conv = next(mod for mod in m.modules() if isinstance(mod, torch.nn.Conv2d))  # the ResNet's first layer
        hook = conv.register_forward_pre_hook(
            lambda mod, args: layouts.append(args[0].is_contiguous(memory_format=torch.channels_last)))
        torch.manual_seed(1)
        with autocast("cpu", "bf16"):
            losses.append(float(m.compute_loss(batch)["loss"].detach()))
        hook.remove()
    assert layouts[0] is True and layouts[-1] is False  # fast: NHWC; plain: NCHW
    assert abs(losses[0] - losses[1]) / losses[1] < 0.02


def test_bf16_falls_back_with_a_notice(monkeypatch):
    import mbabench.precision as P

    monkeypatch.setattr(P, "bf16_supported", lambda device: False)
    notes = []
    assert resolve_precision("bf16", torch.device("cpu"), notice=notes.append) == "fp32"
    assert len(notes) == 1 and "fp32" in notes[0]
    assert resolve_precision("fp32", torch.device("cpu"), notice=notes.append) == "fp32" and len(notes) == 1
