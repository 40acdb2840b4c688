"""Frames of MuJoCo states, rendered headless with MuJoCo's own renderer (no display needed).

``FrameRenderer(mj_model)`` draws the model at given ``qpos`` (and ``qvel``) through an offscreen
OpenGL context: EGL (Mesa's software rasteriser works without a GPU or ``/dev/dri``) or OSMesa.
The backend is ``MUJOCO_GL`` when that names one of them, else the first of EGL, OSMesa that
renders a test frame in a child process (a failed attempt in this process would pin PyOpenGL to
the wrong platform)::

    with FrameRenderer(env.brax_env.sys.mj_model, width=320, height=240) as r:
        frames = r.render_all(qpos)            # qpos [T, nq] -> [T, 240, 320, 3] uint8

On Debian / Ubuntu the libraries are ``libegl1 libegl-mesa0`` (EGL) or ``libosmesa6`` (OSMesa);
``torcs/install.sh`` installs the EGL pair.  Without either, ``HeadlessGLUnavailable`` says so.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys

import numpy as np

__all__ = ["BACKENDS", "FrameRenderer", "HeadlessGLUnavailable", "headless_backend"]

BACKENDS: tuple[str, ...] = ("egl", "osmesa")
INSTALL_HINT = "apt-get install libegl1 libegl-mesa0 (EGL) or libosmesa6 (OSMesa)"

_PROBE = """
import os, sys
try:
    import mujoco
    from mujoco.{backend} import GLContext
    ctx = GLContext(16, 16)
    ctx.make_current()
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100).free()
    ctx.free()
except Exception as e:
    sys.stderr.write((type(e).__name__ + ": " + str(e)).splitlines()[0][:300])
    sys.stderr.flush()
    os._exit(1)  # no finalisers: a half-made context's __del__ would only add noise
"""


class HeadlessGLUnavailable(OSError):
    """No offscreen OpenGL backend (EGL or OSMesa) works in this environment."""


def _renders(backend: str) -> str | None:
    """``None`` if ``backend`` draws a frame in a child process, else the child's last error line."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE.format(backend=backend)], env=env,
                             capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as e:
        return str(e)
    if res.returncode == 0:
        return None
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {res.returncode}"  # the probe's own one-line message


@functools.cache
def headless_backend() -> str:
    """The offscreen GL backend to render with: ``"egl"`` or ``"osmesa"`` (checked once per process).

    Raises:
      HeadlessGLUnavailable: neither works; the message names what each attempt said and what to
        install.
    """
    asked = os.environ.get("MUJOCO_GL", "").strip().lower()
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if asked in BACKENDS:
        candidates = (asked,)
    elif platform in BACKENDS:  # PyOpenGL is pinned to this platform in this process
        candidates = (platform,)
    else:
        candidates = BACKENDS
    errors = {}
    for backend in candidates:
        err = _renders(backend)
        if err is None:
            return backend
        errors[backend] = err
    said = "; ".join(f"{b}: {e}" for b, e in errors.items())
    raise HeadlessGLUnavailable(f"no headless OpenGL for MuJoCo's renderer ({said}); {INSTALL_HINT}")


def _context_class(backend: str):
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            from mujoco.osmesa import GLContext
    except ImportError as e:  # PyOpenGL already set up for another platform in this process
        raise HeadlessGLUnavailable(f"cannot use {backend} in this process: {e}") from e
    return GLContext


class FrameRenderer:
    """Offscreen frames of one ``mujoco.MjModel`` at given joint positions.

    Args:
      model: the ``mujoco.MjModel`` (for a cpjax MuJoCo task: ``env.brax_env.sys.mj_model``).
      width, height: frame size in pixels, at most the model's offscreen buffer
        (``model.vis.global_.offwidth`` x ``offheight``, 640 x 480 for brax's tasks).
      camera: a camera name or id of the model, ``None`` for its first camera (brax's locomotion
        tasks have a ``track`` camera that follows the torso) or a free camera if it has none.
    Raises:
      ValueError: a frame larger than the offscreen buffer, or an unknown camera.
      HeadlessGLUnavailable: no offscreen GL backend works.
    """

    def __init__(self, model, width: int = 320, height: int = 240, camera: str | int | None = None):
        import mujoco

        off_w, off_h = model.vis.global_.offwidth, model.vis.global_.offheight
        if not (0 < width <= off_w and 0 < height <= off_h):
            raise ValueError(f"frame {width}x{height} must be within the model's offscreen buffer {off_w}x{off_h}")
        self.model, self.width, self.height = model, int(width), int(height)
        self.camera = mujoco.MjvCamera()
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) if isinstance(camera, str) else camera
        if cam_id is None and model.ncam:
            cam_id = 0
        if cam_id is not None and not 0 <= cam_id < model.ncam:
            raise ValueError(f"unknown camera {camera!r}; the model has {model.ncam}")
        if cam_id is None:  # the whole model from slightly above (MuJoCo's default looks down at 45°)
            mujoco.mjv_defaultFreeCamera(model, self.camera)
            self.camera.distance, self.camera.elevation = model.stat.extent, -15.0
        else:
            self.camera.type, self.camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, cam_id
        self._data = mujoco.MjData(model)
        self._ctx = _context_class(headless_backend())(self.width, self.height)
        self._ctx.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=10_000)
        self._option = mujoco.MjvOption()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._viewport = mujoco.MjrRect(0, 0, self.width, self.height)

    def render(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> np.ndarray:
        """One frame ``[height, width, 3]`` uint8 of the model at ``qpos [nq]`` (``qvel [nv]``)."""
        import mujoco

        d = self._data
        d.qpos[:] = qpos
        d.qvel[:] = 0.0 if qvel is None else qvel
        mujoco.mj_forward(self.model, d)
        self._ctx.make_current()
        mujoco.mjv_updateScene(self.model, d, self._option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._viewport, self._scene, self._con)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, self._viewport, self._con)
        return rgb[::-1].copy()  # OpenGL's first row is the bottom one

    def render_all(self, qpos: np.ndarray, qvel: np.ndarray | None = None) -> np.ndarray:
        """Frames ``[T, height, width, 3]`` uint8 of ``qpos [T, nq]`` (``qvel [T, nv]``)."""
        if len(qpos) == 0:
            return np.zeros((0, self.height, self.width, 3), np.uint8)
        qvel = [None] * len(qpos) if qvel is None else qvel
        return np.stack([self.render(q, v) for q, v in zip(qpos, qvel)])

    def close(self) -> None:
        if self._ctx is not None:
            self._con.free()
            self._ctx.free()
            self._ctx = None

    def __enter__(self) -> "FrameRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
