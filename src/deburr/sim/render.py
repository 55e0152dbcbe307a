"""Off-screen rendering of the simulated world to MP4 (MuJoCo's renderer + imageio-ffmpeg).

The GL context is made here, not by ``mujoco.Renderer``: mujoco picks its default backend from
``MUJOCO_GL`` when it is first imported (GLFW, which needs a screen, when unset), which may have
happened before this module is imported. :func:`gl_context` uses ``MUJOCO_GL`` when it names an
off-screen backend (``egl`` or ``osmesa``), otherwise EGL, then OSMesa, and raises
:class:`RenderError` naming both failures when neither works.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # for any mujoco.Renderer made after this import


class RenderError(RuntimeError):
    """No off-screen GL backend, or the video cannot be written."""


_BACKEND: str | None = None


def gl_context(width: int, height: int):
    """A current off-screen GL context (EGL, else OSMesa) and the backend's name."""
    global _BACKEND
    wanted = os.environ.get("MUJOCO_GL", "").lower()
    order = [wanted] if wanted in ("egl", "osmesa") else []
    order += [b for b in ("egl", "osmesa") if b not in order]
    if _BACKEND is not None:  # PyOpenGL fixes its platform once per process
        order = [_BACKEND]
    errors = []
    for backend in order:
        try:
            if backend == "egl":
                from mujoco.egl import GLContext
            else:
                from mujoco.osmesa import GLContext
            ctx = GLContext(width, height)
            ctx.make_current()
        except Exception as exc:  # a missing library or a context that cannot be made
            errors.append(f"{backend}: {type(exc).__name__}: {exc}")
            continue
        _BACKEND = backend
        return ctx, backend
    raise RenderError("no off-screen GL backend works here (" + "; ".join(errors) + ")")


class VideoRecorder:
    """Collect frames of an MjModel/MjData at ``fps`` and write them to an MP4 file (H.264).

    Call :meth:`capture` every physics step; a frame is rendered only when one is due (every
    1/fps s of simulated time), so recording costs nothing between frames."""

    def __init__(self, model: mujoco.MjModel, path: str | Path, fps: int = 30, width: int = 640,
                 height: int = 360, camera: str = "overview"):
        if fps <= 0 or width <= 0 or height <= 0:
            raise RenderError(f"VideoRecorder: fps, width and height must be positive, got {fps}, {width}, {height}")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise RenderError(f"VideoRecorder: {width}x{height} exceeds the model's off-screen buffer "
                              f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise RenderError(f"VideoRecorder: no camera '{camera}' in the model")
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise RenderError(f"VideoRecorder: folder '{self.path.parent}' does not exist")
        self.model, self.fps, self.width, self.height = model, int(fps), int(width), int(height)
        self._ctx, self.backend = gl_context(self.width, self.height)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = cam_id
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        import imageio.v2 as imageio

        try:
            self._writer = imageio.get_writer(str(self.path), fps=self.fps, codec="libx264", quality=7,
                                              macro_block_size=8, ffmpeg_log_level="error")
        except Exception as exc:
            raise RenderError(f"VideoRecorder: cannot open '{self.path}' for writing: {exc}") from None
        self._next_t = -np.inf
        self.frames = 0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """One RGB image (height, width, 3) of ``data`` from the recorder's camera."""
        self._ctx.make_current()
        mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, self._cam, mujoco.mjtCatBit.mjCAT_ALL,
                               self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return np.flipud(self._rgb).copy()

    def capture(self, data: mujoco.MjData, force: bool = False) -> bool:
        """Write a frame if one is due at ``data.time`` (or ``force``); True if one was written."""
        if not force and data.time + 1e-9 < self._next_t:
            return False
        self._writer.append_data(self.render(data))
        self.frames += 1
        t0 = data.time if self._next_t == -np.inf else self._next_t
        self._next_t = t0 + 1.0 / self.fps
        return True

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self._con.free()
            self._ctx.free()
        return self.path

    def __enter__(self) -> "VideoRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
