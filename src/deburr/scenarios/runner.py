"""One closed-loop episode in the simulated world: a sequence of hole tasks, recorded and saved.

Shared by the three scenarios: they differ in the scene, the MPC settings, where the joint
references of the approaches come from (baseline interpolation, the planner's dataset, the
diffusion prior) and the disturbances; the episode itself is this one function.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from deburr.scenarios.loop import ComputeStall, run_closed_loop
from deburr.control.classical import make_controller
from deburr.eval.metrics import force_manipulability, run_metrics
from deburr.eval.runlog import RunLogRecorder, to_jsonable
from deburr.models.geometry import build_collision_model
from deburr.models.robot import RobotModel
from deburr.models.scene import Scene
from deburr.scenarios.config import RunConfig
from deburr.scenarios.manifest import utc_now, write_manifest
from deburr.sim.world import Disturbance, SensorDropout, World
from deburr.task.timeline import DEBURRING, HoleTask


def obstacle_segments_xy(scene: Scene, around: np.ndarray, half_length: float = 0.3) -> list:
    """Traces [[x0, y0], [x1, y1]] [m] of the vertical plane obstacles in the x-y plane, for the plots."""
    segs = []
    for o in scene.obstacles:
        if o.type == "plane" and abs(o.normal[2]) < 0.9:
            d = np.cross(o.normal, [0.0, 0.0, 1.0])
            d /= np.linalg.norm(d)
            foot = around - o.normal * (o.normal @ (around - o.point))  # projection onto the plane
            a, b = foot - half_length * d, foot + half_length * d
            segs.append([[float(a[0]), float(a[1])], [float(b[0]), float(b[1])]])
    return segs


def video_views(tasks: list[HoleTask]):
    """The video's camera (robot base and every hole in view), its close-up of the active hole and
    the bottom corner for the close-up: the one away from the holes."""
    from deburr.sim.render import View, frame_view, screen_side

    holes = np.array([t.hole.center for t in tasks])
    view = frame_view(np.zeros(3), holes)
    inset = View(tuple(float(x) for x in tasks[0].hole.center), 0.15, view.azimuth, -35.0)
    corner = "left" if screen_side(view, holes.mean(axis=0)) == "right" else "right"
    return view, inset, corner


def run_episode(robot: RobotModel, scene: Scene, tasks: list[HoleTask], config: RunConfig, out: Path,
                meta: dict, q_start: np.ndarray, disturbances: tuple[Disturbance, ...] = (), video: bool = True,
                progress: bool = True, duration: float | None = None, label: str = "closed loop",
                world_scene: Scene | None = None, watch_pairs: tuple = (), watch_scene: Scene | None = None,
                controller: str = "ffmpc", controller_options: dict | None = None,
                dropouts: tuple[SensorDropout, ...] = (), stalls: tuple[ComputeStall, ...] = ()) -> Path:
    """Run ``tasks`` from ``q_start`` under ``config`` and save the run log, ``manifest.json`` (and video) into
    ``out``.

    ``world_scene`` (default ``scene``) is the scene the simulated world is built from: a different
    one models a workpiece placed with a pose error the controller does not know. The run log holds
    the distance of every pair the MPC constrains and of ``watch_pairs`` (robot capsule, solid of
    ``watch_scene``, default ``scene``; e.g. the forearm and a wall that this run leaves out), in the
    controller's collision model. ``controller`` names the controller
    (:func:`deburr.control.classical.make_controller`: "ffmpc", the force-feedback MPC, or "classical", the rigid
    pose-tracking baseline, with ``controller_options``). ``dropouts``: windows in which the F/T sensor gives no reading; ``stalls``: pauses of the controller's
    computer (:class:`~deburr.scenarios.loop.ComputeStall`).

    Interrupted (KeyboardInterrupt), the run keeps what it recorded: the partial run log, ``metrics.json``
    and ``manifest.json``, each marked ``"interrupted": true``; then the interrupt goes on up."""
    started = utc_now()
    settings = config.mpc
    # the whole-body constraint also keeps the tip off the plates of the holes it is not working on
    cm = build_collision_model(robot, scene, tip_plates=settings.collision == "wholebody")
    constrained = [tuple(p) for p in settings.collision_pairs]
    watched = constrained + [tuple(p) for p in watch_pairs if tuple(p) not in constrained]
    watch_cm = cm if watch_scene is None else build_collision_model(robot, watch_scene)
    world = World(robot, world_scene or scene, config.world, config.sensor, seed=config.seed,
                  disturbances=disturbances, dropouts=dropouts)
    world.reset(q_start)
    options = dict(controller_options or {})
    mpc = make_controller(controller, robot, cm, settings, q_start, **options)
    meta = dict(meta)
    meta.update({
        "mpc_rate_hz": settings.rate_hz, "horizon_s": settings.horizon_s, "n_nodes": settings.n_nodes,
        "max_sqp_iters": settings.max_sqp_iters, "max_qp_iters": settings.max_qp_iters,
        "solve_timing": settings.solve_timing, "contact": settings.contact if controller == "ffmpc" else "rigid",
        "controller": controller, "controller_options": options, "friction_cone": bool(settings.friction_cone),
        "collision_pairs": [list(p) for p in settings.collision_pairs], "collision": settings.collision,
        "collision_slots": settings.collision_slots if settings.collision == "wholebody" else 0,
        "mu": config.world.friction,  # the friction the world was built with (metrics judge the cone by it)
        "scene": scene.name, "seed": config.seed,
        "holes": [{"name": t.hole.name, "center": t.hole.center.tolist(), "axis": t.hole.axis.tolist()}
                  for t in tasks],
        "phase_bounds_s": [(t.bounds + t.t0).tolist() for t in tasks],
        "tilts_deg": list(tasks[0].timing.tilts_deg), "pass_duration_s": tasks[0].timing.pass_duration,
        "obstacle_segments_xy": obstacle_segments_xy(scene, tasks[0].hole.center),
        "disturbances": [{"body": d.body, "wrench": d.wrench.tolist(), "t_start": d.t_start, "t_end": d.t_end}
                         for d in disturbances],
        "collision_eps": settings.collision_eps,
        "clearance_pairs": [[a, b, (a, b) in constrained] for a, b in watched],
        "sensor_dropouts": [[d.t_start, d.t_end] for d in dropouts],
        "compute_stalls": [[c.t, c.duration] for c in stalls],
    })
    full = float(tasks[-1].t0 + tasks[-1].duration)
    total = duration if duration is not None else full
    # a run asked to stop before the task's end says so (the report marks it and hides the paper's numbers)
    meta.update({"duration_full_s": full, "duration_requested_s": float(total),
                 "truncated": bool(total < full - 1e-9)})
    rec = RunLogRecorder(capacity_steps=int(round(total / world.dt)) + 10,
                         capacity_solves=int(total * settings.rate_hz) + 10,
                         meta=meta)
    out.mkdir(parents=True, exist_ok=True)
    recorder = None
    if video:
        from deburr.sim.render import RenderError, VideoRecorder

        view, inset, corner = video_views(tasks)
        first = tasks[0]
        poster_t = first.t0 + first.bounds[DEBURRING] + 0.5 * first.timing.pass_duration  # mid first pass
        try:
            recorder = VideoRecorder(world.model, out / "run.mp4", fps=25, width=1280, height=720, view=view,
                                     inset=inset, inset_corner=corner, poster_time=min(poster_t, total),
                                     title=f"{meta.get('condition', label)} (simulated)")
        except RenderError as exc:
            print(f"deburr: no video ({exc})")
    interrupted = False
    try:
        run_closed_loop(world, mpc, tasks, rec, duration=duration, video=recorder, progress=progress, label=label,
                        collision_model=watch_cm, clearance_pairs=watched, stalls=stalls)
    except KeyboardInterrupt:
        interrupted = True
    except BaseException:
        if recorder is not None:  # no half a minute of rendering after a failure
            recorder.abort()
        raise
    if recorder is not None:
        if interrupted:  # nor after a Ctrl-C
            recorder.abort()
        else:
            frames = recorder.frames
            try:
                recorder.close(progress=progress)
                rec.meta["video"] = {"file": recorder.path.name, "poster": recorder.poster_path.name,
                                     "frames": frames, "width": recorder.width, "height": recorder.height,
                                     "render_s": recorder.render_s}
            except Exception as exc:  # the run log matters more than its video
                print(f"deburr: video not written ({type(exc).__name__}: {exc})")
    rec.meta["interrupted"] = interrupted
    rec.meta["ft_dropped_readings"] = world.dropped_readings
    log = rec.finish()
    # force manipulability at each hole's deburring pose (mid-deburring configuration of the run)
    for i, t in enumerate(tasks):
        k = int(np.searchsorted(log.t, t.t0 + t.bounds[DEBURRING] + 0.5 * t.timing.deburring))
        if len(log.t):
            q = log.q[min(k, len(log.t) - 1)]
            log.meta["holes"][i]["force_manipulability"] = force_manipulability(robot.tip_jacobian(q))
    log.save(out)
    write_manifest(out, config, started, extra={"label": label, "duration_s": total, "controller": controller,
                                               "controller_options": options, "interrupted": interrupted})
    if interrupted:
        metrics = {**run_metrics(log), "interrupted": True, "simulated_s": float(log.t[-1]) if len(log.t) else 0.0}
        (out / "metrics.json").write_text(json.dumps(to_jsonable(metrics), indent=2))
        raise KeyboardInterrupt
    return out
