"""Off-screen rendering of the simulated world to MP4 (MuJoCo's renderer + imageio-ffmpeg).

The recorder stores the state of each due frame during the run (a copy of ``qpos`` and the overlay
text: microseconds) and renders and encodes the frames when it is closed, so the closed loop is not
slowed by the renderer (a software GL renderer takes tens of milliseconds per 1280x720 frame). The
view is a free camera framed on the robot base and the hole(s) (:func:`frame_view`), with a close-up
of the active hole inset in a corner and a text overlay (time, phase, normal force) drawn by MuJoCo's
own font renderer; a poster frame is written as a PNG beside the MP4.

The GL context is made here, not by ``mujoco.Renderer``: mujoco picks its default backend from
``MUJOCO_GL`` when it is first imported (GLFW, which needs a screen, when unset), which may have
happened before this module is imported. :func:`gl_context` uses ``MUJOCO_GL`` when it names an
off-screen backend (``egl`` or ``osmesa``), otherwise EGL, then OSMesa, and raises
:class:`RenderError` naming both failures when neither works.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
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


@dataclass(frozen=True)
class View:
    """A free camera: the point it looks at [m], its distance [m] and angles [deg] (MuJoCo's)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float


def frame_view(base: np.ndarray, targets: np.ndarray, fovy_deg: float = 45.0, aspect: float = 16 / 9,
               arm_height: float = 0.85, elevation: float = -22.0, margin: float = 1.12) -> View:
    """A view of the robot standing at ``base`` (3,) and the points ``targets`` (K, 3) (the holes).

    It looks at the midpoint between the base and the targets' centroid, raised to mid arm height;
    from the front-right of the base-to-target direction (45 deg off it, so that the arm and the
    holes do not hide each other), slightly from above; the distance is the smallest at which the
    sphere around the base, its top (``arm_height`` above it) and every target fits the narrower
    field of view, times ``margin``."""
    base = np.asarray(base, float).reshape(3)
    targets = np.asarray(targets, float).reshape(-1, 3)
    centroid = targets.mean(axis=0)
    look = 0.5 * (base + centroid)
    top = base + np.array([0.0, 0.0, arm_height])
    look[2] = 0.5 * (min(base[2], targets[:, 2].min()) + top[2])
    pts = np.vstack([base, top, targets])
    radius = float(np.max(np.linalg.norm(pts - look, axis=1)))
    half = np.deg2rad(fovy_deg) / 2
    half = min(half, np.arctan(aspect * np.tan(half)))
    distance = margin * radius / np.sin(half)
    d = centroid[:2] - base[:2]
    heading = np.degrees(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 1e-6 else 0.0
    return View(tuple(float(x) for x in look), float(distance), float(heading + 135.0), float(elevation))


def screen_side(view: View, point) -> str:
    """"left" or "right": the half of the picture of ``view`` in which ``point`` (3,) appears."""
    az, el = np.deg2rad(view.azimuth), np.deg2rad(view.elevation)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    return "right" if (np.asarray(point, float) - np.asarray(view.lookat)) @ right > 0 else "left"


@dataclass
class _Frame:
    time: float
    qpos: np.ndarray
    text: tuple[str, str]  # overlay: labels, values (one line each)
    inset: tuple[float, float, float] | None  # point the close-up looks at


class VideoRecorder:
    """Frames of an MjModel/MjData at ``fps`` written to an MP4 file (H.264) when closed.

    Call :meth:`capture` every physics step; a frame is due every 1/fps s of simulated time and
    only then is the state copied. ``view`` (a :class:`View`) gives a free camera; without it the
    model's camera ``camera`` is used. ``inset`` (a :class:`View`, its ``lookat`` replaced by the
    point a frame names) adds a close-up in the bottom ``inset_corner`` ("right" or "left").
    :meth:`close` renders every frame (anti-aliasing and shadows off: they cost 5-10x on a
    software renderer), encodes the MP4 and writes the frame nearest ``poster_time`` [s] (else the
    middle one) as ``<stem>.png``."""

    def __init__(self, model: mujoco.MjModel, path: str | Path, fps: int = 25, width: int = 1280,
                 height: int = 720, camera: str = "overview", view: View | None = None,
                 inset: View | None = None, poster_time: float | None = None, title: str = "",
                 inset_corner: str = "right"):
        if fps <= 0 or width <= 0 or height <= 0:
            raise RenderError(f"VideoRecorder: fps, width and height must be positive, got {fps}, {width}, {height}")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise RenderError(f"VideoRecorder: {width}x{height} exceeds the model's off-screen buffer "
                              f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        cam_id = -1
        if view is None:
            cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                raise RenderError(f"VideoRecorder: no camera '{camera}' in the model")
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise RenderError(f"VideoRecorder: folder '{self.path.parent}' does not exist")
        self.model, self.fps, self.width, self.height = model, int(fps), int(width), int(height)
        self.poster_path = self.path.with_suffix(".png")
        self.poster_time, self.title = poster_time, title
        self._view, self._inset = view, inset
        self._ctx, self.backend = gl_context(self.width, self.height)
        self._data = mujoco.MjData(model)
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._cam = mujoco.MjvCamera()
        if view is None:
            self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            self._cam.fixedcamid = cam_id
        else:
            self._set_free(self._cam, view)
        self._inset_cam = mujoco.MjvCamera()
        if inset is not None:
            self._set_free(self._inset_cam, inset)
        self._opt = mujoco.MjvOption()
        self._pert = mujoco.MjvPerturb()
        samples = model.vis.quality.offsamples
        model.vis.quality.offsamples = 0  # the context's buffer is made now: no multisampling
        try:
            font = mujoco.mjtFontScale.mjFONTSCALE_200 if height >= 540 else mujoco.mjtFontScale.mjFONTSCALE_100
            self._con = mujoco.MjrContext(model, font)
        finally:
            model.vis.quality.offsamples = samples
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        iw, ih = self.width // 3, self.height // 3
        pad = max(4, self.width // 80)
        x0 = self.width - iw - pad if inset_corner == "right" else pad
        self._inset_rect = mujoco.MjrRect(x0, pad, iw, ih)
        self._border = mujoco.MjrRect(x0 - 3, pad - 3, iw + 6, ih + 6)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        import imageio.v2 as imageio

        self._imageio = imageio
        try:
            self._writer = imageio.get_writer(str(self.path), fps=self.fps, codec="libx264", quality=7,
                                              macro_block_size=8, ffmpeg_log_level="error")
        except Exception as exc:
            raise RenderError(f"VideoRecorder: cannot open '{self.path}' for writing: {exc}") from None
        self._next_t = -np.inf
        self._frames: list[_Frame] = []
        self.render_s = 0.0  # wall time spent rendering and encoding in close()

    @staticmethod
    def _set_free(cam, view: View) -> None:
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = view.lookat
        cam.distance = view.distance
        cam.azimuth = view.azimuth
        cam.elevation = view.elevation

    @property
    def frames(self) -> int:
        return len(self._frames)

    def render(self, data: mujoco.MjData, text: tuple[str, str] | None = None,
               inset_at=None) -> np.ndarray:
        """One RGB image (height, width, 3) of ``data``: the main view, the close-up when an inset
        view and ``inset_at`` are given, and the overlay ``text`` (labels, values)."""
        self._ctx.make_current()
        mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, self._cam, mujoco.mjtCatBit.mjCAT_ALL,
                               self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        if self._inset is not None and inset_at is not None:
            self._inset_cam.lookat[:] = inset_at
            mujoco.mjv_updateScene(self.model, data, self._opt, self._pert, self._inset_cam,
                                   mujoco.mjtCatBit.mjCAT_ALL, self._scene)
            mujoco.mjr_rectangle(self._border, 1.0, 1.0, 1.0, 1.0)
            mujoco.mjr_render(self._inset_rect, self._scene, self._con)
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, self._inset_rect,
                               "close-up of the hole", "", self._con)
        if text is not None:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPLEFT, self._rect,
                               text[0], text[1], self._con)
        if self.title:
            mujoco.mjr_overlay(mujoco.mjtFont.mjFONT_NORMAL, mujoco.mjtGridPos.mjGRID_TOPRIGHT, self._rect,
                               self.title, "", self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return np.flipud(self._rgb).copy()

    def due(self, t: float) -> bool:
        """Whether a frame is due at simulated time ``t`` [s]."""
        return t + 1e-9 >= self._next_t

    def capture(self, data: mujoco.MjData, force: bool = False, text: tuple[str, str] | None = None,
                inset_at=None) -> bool:
        """Keep a frame of ``data`` if one is due at ``data.time`` (or ``force``); True if kept.
        ``text``: overlay (labels, values), lines separated by newlines; ``inset_at``: the point
        (3,) the close-up looks at."""
        if not force and data.time + 1e-9 < self._next_t:
            return False
        inset = None if inset_at is None else tuple(float(x) for x in inset_at)
        self._frames.append(_Frame(float(data.time), data.qpos.copy(), text or ("", ""), inset))
        t0 = data.time if self._next_t == -np.inf else self._next_t
        self._next_t = t0 + 1.0 / self.fps
        return True

    def close(self, progress: bool = False) -> Path:
        """Render and encode every kept frame (a progress bar with ``progress``), write the poster
        PNG; returns the MP4's path."""
        if self._writer is None:
            return self.path
        import time

        from tqdm import tqdm

        w0 = time.perf_counter()
        try:
            if self._frames:
                times = np.array([f.time for f in self._frames])
                k_poster = (int(np.argmin(np.abs(times - self.poster_time))) if self.poster_time is not None
                            else len(self._frames) // 2)
                d = self._data
                bar = tqdm(self._frames, desc="video", unit="frame", disable=not progress, mininterval=1.0)
                for k, f in enumerate(bar):
                    d.qpos[:] = f.qpos
                    d.time = f.time
                    mujoco.mj_kinematics(self.model, d)
                    mujoco.mj_camlight(self.model, d)
                    img = self.render(d, f.text if any(f.text) else None, f.inset)
                    self._writer.append_data(img)
                    if k == k_poster:
                        self._imageio.imwrite(str(self.poster_path), img)
        finally:
            self._writer.close()
            self._writer = None
            self._con.free()
            self._ctx.free()
            self.render_s = time.perf_counter() - w0
        return self.path

    def abort(self) -> None:
        """Drop the kept frames and release the writer and the GL context (no video is rendered)."""
        self._frames.clear()
        try:
            self.close()
        finally:
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> "VideoRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
