"""Rendering a few frames of the world into a tiny MP4."""

import numpy as np
import pytest

from deburr.sim import render  # chooses the GL backend before mujoco is imported elsewhere


def test_renders_a_tiny_mp4(robot, scene, tmp_path):
    import imageio.v2 as imageio

    from deburr.models.robot import Q_HOME
    from deburr.sim.world import SensorNoise, World

    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    try:
        rec = render.VideoRecorder(world.model, tmp_path / "clip.mp4", fps=30, width=160, height=96)
    except render.RenderError as exc:
        pytest.skip(f"no off-screen GL backend here: {exc}")
    with rec:
        for _ in range(200):  # 0.2 s -> 6 frames at 30 fps
            world.step(world.data.qfrc_bias[:7].copy())
            rec.capture(world.data)
    assert rec.frames == 6
    frames = imageio.mimread(str(tmp_path / "clip.mp4"))
    assert len(frames) == 6 and frames[0].shape == (96, 160, 3)
    assert np.asarray(frames[0]).std() > 5  # not a blank image


def test_bad_arguments(robot, scene, tmp_path):
    from deburr.models.mujoco_world import build_mujoco

    model = build_mujoco(robot, scene)
    with pytest.raises(render.RenderError, match="no camera"):
        render.VideoRecorder(model, tmp_path / "x.mp4", camera="nope")
    with pytest.raises(render.RenderError, match="does not exist"):
        render.VideoRecorder(model, tmp_path / "missing" / "x.mp4")


def test_framed_view_overlay_inset_and_poster(robot, scene, tmp_path):
    import imageio.v2 as imageio

    from deburr.models.robot import Q_HOME
    from deburr.sim.world import SensorNoise, World

    world = World(robot, scene, noise=SensorNoise.none())
    world.reset(Q_HOME)
    hole = scene.holes[0].center
    view = render.frame_view(np.zeros(3), hole[None])
    assert np.allclose(view.lookat[:2], 0.5 * hole[:2])  # between the base and the hole
    try:
        rec = render.VideoRecorder(world.model, tmp_path / "clip.mp4", fps=25, width=320, height=176, view=view,
                                   inset=render.View(tuple(hole), 0.15, view.azimuth, -35.0), poster_time=0.04,
                                   title="test (simulated)")
    except render.RenderError as exc:
        pytest.skip(f"no off-screen GL backend here: {exc}")
    plain = rec.render(world.data)
    with rec:
        for _ in range(100):  # 0.1 s -> 3 frames at 25 fps
            world.step(world.data.qfrc_bias[:7].copy())
            if rec.due(world.data.time):
                rec.capture(world.data, text=("time\nphase", f"{world.data.time:.2f} s\ntrajectory"), inset_at=hole)
    assert rec.frames == 3 and rec.poster_path == tmp_path / "clip.png"
    frames = imageio.mimread(str(tmp_path / "clip.mp4"))
    assert len(frames) == 3 and frames[0].shape == (176, 320, 3)
    poster = imageio.imread(str(tmp_path / "clip.png"))
    assert poster.shape == (176, 320, 3)
    # the overlay (top left) and the inset (bottom right) change the picture there
    assert np.abs(poster[:30, :80].astype(float) - plain[:30, :80]).mean() > 5
    assert np.abs(poster[-60:, -100:].astype(float) - plain[-60:, -100:]).mean() > 5
    # no black void behind the scene: the sky is drawn
    assert (poster.sum(axis=2) < 30).mean() < 0.05


@pytest.mark.parametrize("holes", [[[0.52, 0.0, 0.0]], [[0.64, 0.0, 0.09], [0.90, 0.24, 0.35], [0.86, -0.31, 0.22]]])
def test_frame_view_keeps_base_arm_and_holes_in_the_picture(holes):
    holes = np.array(holes)
    v = render.frame_view(np.zeros(3), holes, fovy_deg=45.0, aspect=16 / 9)
    az, el = np.deg2rad(v.azimuth), np.deg2rad(v.elevation)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    eye = np.asarray(v.lookat) - v.distance * fwd
    t = np.tan(np.deg2rad(45.0) / 2)
    for p in [np.zeros(3), np.array([0, 0, 0.85]), *holes]:
        d = p - eye
        depth = d @ fwd
        assert depth > 0
        assert abs(d @ up / depth) < t and abs(d @ right / depth) < t * 16 / 9
    assert render.screen_side(v, holes.mean(axis=0)) == "right"


def test_abort_writes_nothing(robot, scene, tmp_path):
    from deburr.models.mujoco_world import build_mujoco

    model = build_mujoco(robot, scene)
    try:
        rec = render.VideoRecorder(model, tmp_path / "x.mp4", width=160, height=96)
    except render.RenderError as exc:
        pytest.skip(f"no off-screen GL backend here: {exc}")
    import mujoco

    rec.capture(mujoco.MjData(model), force=True)
    rec.abort()
    assert not (tmp_path / "x.mp4").exists() and not (tmp_path / "x.png").exists()
