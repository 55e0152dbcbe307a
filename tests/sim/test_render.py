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
