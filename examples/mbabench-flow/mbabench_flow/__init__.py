"""`flow`: DP3's point-cloud encoder and denoiser UNet with a flow-matching action head instead of DDIM.

Rectified flow / conditional flow matching (Lipman et al. 2023; Liu et al. 2023), as recent
vision-language-action policies use for their action experts: a straight path x_t = (1 - t) z + t x
from Gaussian noise z to the normalized action chunk x, the UNet trained to predict its constant
velocity x - z at a uniformly drawn t, and a chunk sampled by integrating that velocity field from
t = 0 to 1 with `num_steps` Euler steps (10 by default, DP3's count of DDIM steps, so both heads cost
the same number of UNet calls per chunk).

Everything else is DP3's (the `dp3` section of the profile: encoder, UNet, horizon and chunking), so
`flow` against `dp3` isolates the generative head, and `flow_mba` (registered automatically: the
policy is an `MBAHost`) asks whether MBA helps a flow-matching policy; its object head is a flow head too.
"""

from __future__ import annotations

from mbabench.policies import PolicySpec
from mbabench.policies.dp3 import build_dp3

from mbabench_flow.head import FlowConfig, FlowHead, FlowPolicy

__all__ = ["POLICY", "FlowConfig", "FlowHead", "FlowPolicy", "build_flow"]
__version__ = "0.1.0"


def build_flow(action_dim: int, agent_pos_dim: int, profile, **task_inputs) -> FlowPolicy:
    """DP3 (`profile.dp3`) with the flow head of `profile.flow`."""
    return build_dp3(action_dim, agent_pos_dim, profile.dp3, policy_class=FlowPolicy, head_config=profile.flow, **task_inputs)


POLICY = PolicySpec(
    name="flow",
    build=build_flow,
    config=FlowConfig,
    profile_defaults={"smoke": FlowConfig(num_steps=3)},  # smoke samples with 3 DDIM steps too
    mba_host=True,
    description="flow matching on DP3's encoder",
)
