"""What the MuJoCo suites' envs (MetaWorld, Adroit) share: the cameras, `observe_keys`, the object
pose read from the simulator, the rollout-video camera and `close`.

Both suites render one observation camera into the camera keys (`point_cloud`, `image`, `depth`)
and a second camera of the same name for videos (`video_frame`, suite contract in
`mbabench.suites.base`), and read `spec.object`'s pose from MuJoCo's body frames. What differs is
small and is a hook each suite overrides: which keys one render gives (`_add_camera_keys`), how
a video frame turns upright (`_video_view`), the video camera's clip planes (`video_clip`) and
what closes the simulator (`_close_simulator`).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from mbabench.suites.base import ObservedKeys, VideoFrame
from mbabench.suites.mujoco_camera import OffscreenCamera


class MujocoSuiteEnv(gym.Env):
    """A suite env on one MuJoCo model. A subclass provides `model` and `data` (MjModel, MjData),
    `task_spec`, `_object_id` (the body of `spec.object`) and `_camera` (the observation
    `OffscreenCamera`, or None without rendering), and the hooks below."""

    metadata = {"render_modes": []}
    video_clip: tuple[float | None, float | None] = (None, None)
    """znear, zfar of the video camera (fractions of the model's extent; None: the model's own)"""

    def __init__(self):
        self._camera = None
        self._video_camera = None  # built on the first video_frame call
        self._observed = ObservedKeys()

    def object_pose(self) -> np.ndarray:
        """(7,) world xyz + wxyz quaternion of `spec.object`, read from MuJoCo (= the point-cloud frame)."""
        data = self.data
        return np.concatenate([data.xpos[self._object_id], data.xquat[self._object_id]]).astype(np.float32)

    def observe_keys(self, keys=None) -> None:
        """The camera keys the next steps compute (suite contract, `mbabench.suites.base`); None = all."""
        self._observed.set(keys)

    def _with_camera_keys(self, obs: dict, every_key: bool = False) -> dict:
        """`obs` (the state keys) and the camera keys: rendered where a key is wanted (`observe_keys`;
        every key after reset), else the last computed value; no render at all for a frame nobody reads."""
        if self._camera is None:
            return obs
        if self._observed.any_wanted(every_key):
            self._camera.render(self.data)
            self._add_camera_keys(obs, every_key)
        return self._observed.complete(obs)

    def _add_camera_keys(self, obs: dict, every_key: bool) -> None:
        """Put the camera keys of the observation camera's fresh render into `obs` (the suite's own)."""
        raise NotImplementedError

    def video_frame(self, size: int = 256) -> VideoFrame:
        """`spec.camera` at `size` x `size`, upright, in its own GL context (the observation camera and
        the simulation are untouched), with the matrices that project world points into it."""
        if self._video_camera is None or self._video_camera.size != size:
            if self._video_camera is not None:
                self._video_camera.close()
            znear, zfar = self.video_clip
            self._video_camera = OffscreenCamera(self.model, self.task_spec.camera, size, znear=znear, zfar=zfar)
        cam, data = self._video_camera, self.data
        cam.render(data)
        K, T = cam.opencv_matrices(data)
        return self._video_view(cam.rgb, K, T)

    def _video_view(self, rgb: np.ndarray, K: np.ndarray, T: np.ndarray) -> VideoFrame:
        """The frame as a person looks at it: OpenGL's rows are bottom-up."""
        return VideoFrame(rgb[::-1].copy(), K, T)

    def close(self) -> None:
        for cam in (self._camera, self._video_camera):
            if cam is not None:
                cam.close()
        self._camera = self._video_camera = None
        self._close_simulator()

    def _close_simulator(self) -> None:
        raise NotImplementedError
