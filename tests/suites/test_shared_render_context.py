"""The envs of one task share one GL and MuJoCo render context (mbabench.suites.mujoco_camera): an env
sees exactly the pixels it saw with a context of its own, whatever the other envs rendered before."""

import numpy as np

from mbabench import constants as C
from mbabench.suites import make_env
from mbabench.suites.mujoco_camera import _RenderContext
from mbabench.tasks import get_task


def test_an_env_renders_the_same_with_a_shared_context_as_with_its_own():
    spec = get_task("metaworld/drawer-open")
    before = dict(_RenderContext._open)  # other tests' envs may still be open
    alone = make_env(spec)
    want, _ = alone.reset(seed=3)
    alone.close()
    assert _RenderContext._open == before  # freed with its last camera (unless another env still uses it)
    first, second = make_env(spec), make_env(spec)
    assert len(_RenderContext._open) <= len(before) + 1  # one context for both
    first.reset(seed=5)  # another scene rendered in the same context first
    got, _ = second.reset(seed=3)
    for key in (C.POINT_CLOUD, C.IMAGE):
        np.testing.assert_array_equal(got[key], want[key])
    first.close()
    second.close()
    assert _RenderContext._open == before
