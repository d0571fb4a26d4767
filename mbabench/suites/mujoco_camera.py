"""A fixed MuJoCo camera rendered offscreen in one GL pass into RGB and metric depth, and the
crop + farthest-point sampling that turns its back-projected depth into DP3's point cloud.

MetaWorld and Adroit both render this way. Written on MuJoCo's GL context + MjrContext rather than
`mujoco.Renderer` because

* one pass gives both buffers (`Renderer` renders RGB and depth in two passes): half the cost;
* depth is read with a reversed Z buffer (`mjDEPTH_ZEROFAR`), precise at range;
* shadows, reflections and multisampling are off: on CPU (Mesa llvmpipe) they cost ~10x and add
  nothing the policies need (docs/platform.md#mujoco-rendering-on-cpu);
* `close()` frees the MjrContext with its own GL context current (`Renderer.close()` destroys the
  GL context first, so its GL objects get freed in whichever context is current, another env's);
* the cameras of one process that render the same assets (the envs of one task in a vector env)
  share one GL context and MjrContext (`_RenderContext`): an MjrContext holds the model's meshes and
  textures, ~110 MB of Mesa's memory per copy on MetaWorld, i.e. ~2 GB for a 20-episode evaluation.
  Each camera keeps its own scene and renders its own model and data, so the pixels are the same as
  with a context of its own (`tests/suites/test_shared_render_context.py`).

Buffers are kept as OpenGL reads them, rows bottom-up; each suite turns them upright its own way
(MetaWorld's corner2 camera is also rolled by 180°).
"""

from __future__ import annotations

import hashlib

import numpy as np

from mbabench.errors import MbabenchError

FPS_TREE_HEIGHT = 3
"""fpsample's kd-tree height for bucket FPS; 3 is fastest for the ~3-7k points left after cropping"""


# What MuJoCo's render context uploads from a model (mjr_makeContext): the arrays of these prefixes, and
# the visual settings that size its buffers and built-in shapes.
_ASSET_PREFIXES = ("tex_", "mesh_", "hfield_", "skin_", "flex_", "mat_")
_VISUAL = ("global_", "quality", "map")


def render_assets_key(model) -> str:
    """A digest of everything an MjrContext takes from `model`: equal digests render alike in one context."""
    digest = hashlib.sha1()
    for name in sorted(dir(model)):
        if name.startswith(_ASSET_PREFIXES):
            value = getattr(model, name)
            if isinstance(value, np.ndarray):
                digest.update(name.encode())
                digest.update(np.ascontiguousarray(value).tobytes())
    for group in _VISUAL:
        part = getattr(model.vis, group)
        digest.update(repr(sorted((k, repr(getattr(part, k))) for k in dir(part) if not k.startswith("_"))).encode())
    return digest.hexdigest()


class _RenderContext:
    """One GL context and MjrContext at one size for one set of render assets, shared by the cameras
    that render them and freed with the last of them."""

    _open: dict[tuple[int, str], "_RenderContext"] = {}

    @classmethod
    def acquire(cls, model, size: int) -> "_RenderContext":
        key = (size, render_assets_key(model))
        ctx = cls._open.get(key)
        if ctx is None:
            ctx = cls._open[key] = cls(model, size, key)
        ctx.users += 1
        return ctx

    def __init__(self, model, size: int, key: tuple[int, str]):
        import mujoco

        self.key, self.users = key, 0
        self.gl = mujoco.GLContext(size, size)
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self.ctx)
        self.ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR

    def release(self) -> None:
        self.users -= 1
        if self.users == 0:
            self.gl.make_current()  # free the GL objects in this context, not in another one that is current
            self.ctx.free()
            self.gl.free()
            del self._open[self.key]


class OffscreenCamera:
    """One fixed camera of `model`, rendered at `size` x `size` pixels.

    `znear` / `zfar` (fractions of the model extent) replace the model's clip planes when given;
    MetaWorld tightens them so the reversed Z buffer keeps millimetre precision at the table.
    """

    def __init__(self, model, camera: str, size: int, *, znear: float | None = None, zfar: float | None = None):
        import mujoco

        from mbabench.suites.base import load_torch_compiler_first

        load_torch_compiler_first()  # before Mesa's LLVM loads (see there)
        self._mj = mujoco
        self.model, self.size = model, size
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam_id < 0:
            raise MbabenchError(f"the MuJoCo model has no camera {camera!r}")
        if size > model.vis.global_.offwidth or size > model.vis.global_.offheight:
            raise MbabenchError(f"render size {size} exceeds MuJoCo's offscreen buffer")
        model.vis.quality.offsamples = 0
        if znear is not None:
            model.vis.map.znear = znear
        if zfar is not None:
            model.vis.map.zfar = zfar
        self._shared = _RenderContext.acquire(model, size)
        self.gl, self.ctx = self._shared.gl, self._shared.ctx
        self.scene = mujoco.MjvScene(model, maxgeom=10_000)
        self.option = mujoco.MjvOption()
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.cam.fixedcamid = self.cam_id
        self.rgb = np.empty((size, size, 3), dtype=np.uint8)
        self.zbuf = np.empty((size, size), dtype=np.float32)
        self.rect = mujoco.MjrRect(0, 0, size, size)
        extent = model.stat.extent
        self.near, self.far = model.vis.map.znear * extent, model.vis.map.zfar * extent
        # Unit-depth ray of every pixel in the camera frame (x right, y up, looking along -z), rows
        # bottom-up like the buffers: row r sits at height (r + 0.5 - size/2).
        f = 0.5 * size / np.tan(np.deg2rad(model.cam_fovy[self.cam_id]) / 2)
        uv = (np.arange(size) + 0.5 - size / 2) / f
        u, v = np.meshgrid(uv, uv)
        self.rays = np.stack([u, v, -np.ones_like(u)], axis=-1).reshape(-1, 3)

    def render(self, data) -> None:
        """Render the current state into `self.rgb` and `self.zbuf` (rows bottom-up)."""
        mj = self._mj
        self.gl.make_current()
        mj.mjv_updateScene(self.model, data, self.option, None, self.cam, mj.mjtCatBit.mjCAT_ALL.value, self.scene)
        self.scene.flags[mj.mjtRndFlag.mjRND_SHADOW] = 0
        self.scene.flags[mj.mjtRndFlag.mjRND_REFLECTION] = 0
        mj.mjr_render(self.rect, self.scene, self.ctx)
        mj.mjr_readPixels(self.rgb, self.zbuf, self.rect, self.ctx)

    def depth(self) -> np.ndarray:
        """(size, size) float32 metric depth along the optical axis, rows bottom-up."""
        z = self.zbuf.astype(np.float64)
        # Undo the reversed-Z perspective projection: z=1 at the near plane, z=0 at the far plane.
        return (self.near * self.far / (z * (self.far - self.near) + self.near)).astype(np.float32)

    def world_points(self, data, depth: np.ndarray) -> np.ndarray:
        """(size*size, 3) world-frame points of a bottom-up `depth`, using the camera's current pose."""
        cam = self.rays * depth.reshape(-1, 1)
        return cam @ data.cam_xmat[self.cam_id].reshape(3, 3).T + data.cam_xpos[self.cam_id]

    def opencv_matrices(self, data) -> tuple[np.ndarray, np.ndarray]:
        """K (3, 3) and world -> camera (4, 4) in OpenCV's convention, for the buffers turned top-down
        (rows flipped): MuJoCo's camera looks along -z with y up, OpenCV's along +z with y down."""
        f = 0.5 * self.size / np.tan(np.deg2rad(self.model.cam_fovy[self.cam_id]) / 2)
        K = np.array([[f, 0.0, self.size / 2], [0.0, f, self.size / 2], [0.0, 0.0, 1.0]])
        R = np.diag([1.0, -1.0, -1.0]) @ data.cam_xmat[self.cam_id].reshape(3, 3).T
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, -R @ data.cam_xpos[self.cam_id]
        return K, T

    def close(self) -> None:
        if self.gl is not None:
            self._shared.release()
            self.gl = self.ctx = None


def crop_and_sample(points: np.ndarray, colors: np.ndarray, lo, hi, n: int) -> np.ndarray:
    """Crop to the open box (lo, hi) and farthest-point-sample n points: (P,3),(P,3) -> (n, 6) float32.

    FPS runs on xyz only from index 0, deterministic as in DP3 (pytorch3d, random_start_point=False).
    DP3 zero-pads when fewer than n points survive the crop; we repeat sampled points instead, so no
    fake point appears at the origin (max-pooling encoders see the same set). It never happens with
    the default cameras and crops.
    """
    import fpsample

    keep = np.all((points > np.asarray(lo)) & (points < np.asarray(hi)), axis=1)
    xyz, rgb = points[keep], colors[keep]
    if len(xyz) == 0:
        raise MbabenchError("the point-cloud crop removed every point; check crop_min/crop_max in tasks.yaml")
    if len(xyz) > n:
        idx = fpsample.bucket_fps_kdline_sampling(xyz, n, h=FPS_TREE_HEIGHT, start_idx=0)
    else:
        idx = np.resize(np.arange(len(xyz)), n)
    return np.concatenate([xyz[idx], rgb[idx]], axis=1).astype(np.float32)
