"""Parameter counts against an independent analytic count of DP3's ConditionalUnet1D (docs/protocol.md#denoiser)."""

import pytest
import torch

from mbabench.policies.dp3 import DP3Config, build_dp3, simple_dp3_unet
from mbabench.policies.unet1d import ConditionalUnet1D, UNetConfig


def n_params(m):
    return sum(p.numel() for p in m.parameters())


def analytic_unet(inp, cond, down=(512, 1024, 2048), k=5, d=128, blocks=2, mid=2):
    """Count written from the architecture description, not from the module."""
    conv = lambda a, b, kk: a * b * kk + b  # noqa: E731
    gn = lambda c: 2 * c  # noqa: E731
    cdim = d + cond

    def res(a, b):
        return conv(a, b, k) + gn(b) + conv(b, b, k) + gn(b) + (cdim * 2 * b + 2 * b) + (conv(a, b, 1) if a != b else 0)

    total = (d * 4 * d + 4 * d) + (4 * d * d + d)  # step embedding MLP
    dims = (inp, *down)
    levels = list(zip(dims[:-1], dims[1:]))
    for i, (a, b) in enumerate(levels):
        total += res(a, b) + (blocks - 1) * res(b, b)
        if i < len(levels) - 1:
            total += conv(b, b, 3)  # downsample
    total += mid * res(down[-1], down[-1])
    for a, b in reversed(levels[1:]):
        total += res(2 * b, a) + (blocks - 1) * res(a, a) + (a * a * 4 + a)  # + transposed-conv upsample
    total += conv(down[0], down[0], k) + gn(down[0]) + conv(down[0], inp, 1)
    return total


def analytic_dp3_encoder(state_dim):
    lin = lambda a, b: a * b + b  # noqa: E731
    pointnet = lin(3, 64) + 128 + lin(64, 128) + 256 + lin(128, 256) + 512 + lin(256, 64) + 128
    return pointnet + lin(state_dim, 64) + lin(64, 64)


def test_dp3_paper_metaworld_count():
    with torch.device("meta"):  # shapes only: no 1 GB allocation
        policy = build_dp3(4, 9, DP3Config())
    assert n_params(policy.encoder) == analytic_dp3_encoder(9) == 63_872
    assert n_params(policy.action_head) == analytic_unet(4, 256) == 255_074_436
    assert n_params(policy) == 255_138_308  # 255.14M, the protocol's DP3 total


@pytest.mark.parametrize("inp,cond", [(26, 256), (9, 256), (4, 288)])
def test_unet_count_other_shapes(inp, cond):
    cfg = UNetConfig(down_dims=(64, 128, 256))
    assert n_params(ConditionalUnet1D(inp, cond, cfg)) == analytic_unet(inp, cond, (64, 128, 256))


def test_simple_dp3_count():
    policy = build_dp3(4, 9, DP3Config(unet=simple_dp3_unet()))
    assert n_params(policy.action_head) == analytic_unet(4, 256, (128, 256, 384), blocks=1, mid=1)
    assert round(n_params(policy) / 1e6, 2) == 7.44


def test_dp_paper_count():
    from mbabench.policies.dp import build_dp
    from mbabench.policies.encoders import resnet18_groupnorm

    with torch.device("meta"):
        policy = build_dp(4, 9)
    resnet = n_params(resnet18_groupnorm())
    assert resnet == 11_176_512  # ResNet-18 without fc; GroupNorm has the same 2C parameters as BatchNorm
    assert n_params(policy.action_head) == analytic_unet(4, 2 * (512 + 9))
    assert n_params(policy) == resnet + analytic_unet(4, 2 * (512 + 9))


def test_unet_shapes_and_horizon_check():
    u = ConditionalUnet1D(4, 8, UNetConfig(down_dims=(16, 32, 64), n_groups=4))
    out = u(torch.randn(3, 16, 4), torch.tensor([0, 5, 99]), torch.randn(3, 8))
    assert out.shape == (3, 16, 4)
    from mbabench.errors import MbabenchError

    with pytest.raises(MbabenchError):
        UNetConfig(down_dims=(16, 32, 64)).check_horizon(6)
