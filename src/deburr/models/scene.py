"""Scenes: table, holes to deburr and obstacles, loaded from YAML and validated.

Frames and conventions (written once, used everywhere):

* every position is in the robot base frame (``world``), in metres;
* a hole's ``axis`` is the unit outward normal of the surface it is drilled in (it points from the
  material towards the robot); the tool presses along ``-axis``, so the contact force exerted by the
  environment on the robot has a positive component ``n^T lambda`` along ``axis`` (f_ref = +30 N);
* a plane obstacle is the half-space behind it: ``normal`` points to the free side.

A hole is built around a countersink (a cone of included angle ``countersink_angle_deg`` from
``countersink_diameter`` at the surface down to the bore ``diameter``); the spherical tip seats on
the cone. Each hole sits in a square plate of ``plate_size`` x ``plate_size`` x ``plate_thickness``
whose top face contains the hole centre. Both worlds are built from these numbers.

File format (see ``deburr/data/scenes/*.yaml``)::

    name: scenario1
    table: {height: -0.01, center: [0.5, 0.0], size: [1.2, 1.2]}   # optional; top face at z=height
    start_q: [7 numbers]                                            # optional
    holes:
      - {name: h1, center: [0.52, 0, 0], axis: [0, 0, 1], diameter: 0.004,
         countersink_angle_deg: 120, countersink_diameter: 0.012}
    obstacles:
      - {type: plane, name: wall, point: [...], normal: [...], tag: wall}
      - {type: box, name: rib, center: [...], size: [...], rpy: [...]}
      - {type: capsule, name: bar, p0: [...], p1: [...], radius: 0.02}
    world: {contact_stiffness: 4.0e4, friction: 0.5}                # optional run-configuration sections
    mpc: {stiffness: 3000.0}                                        # (mpc, world, sensor, timing): see
                                                                    # deburr.scenarios.config
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import yaml

from deburr.models.errors import ConfigError

OBSTACLE_TYPES = ("plane", "box", "capsule")


def frame_from_axis(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector z (the first column is chosen stably)."""
    z = np.asarray(z, float) / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class Hole:
    name: str
    center: np.ndarray  # (3,) [m] hole centre on the surface
    axis: np.ndarray  # (3,) unit outward surface normal
    diameter: float = 0.004  # [m] bore
    countersink_angle_deg: float = 120.0  # [deg] included angle of the cone
    countersink_diameter: float = 0.012  # [m] cone diameter at the surface
    plate_size: float = 0.08  # [m]
    plate_thickness: float = 0.01  # [m]

    @property
    def half_angle(self) -> float:
        """Cone half-angle from the axis [rad]."""
        return math.radians(self.countersink_angle_deg) / 2

    def rotation(self) -> np.ndarray:
        """hole_to_world rotation (z = axis)."""
        return frame_from_axis(self.axis)

    def seat_depth(self, tip_radius: float) -> float:
        """Signed height [m] of a seated tip centre above the surface, along the axis.

        A sphere of radius rho resting in a cone of half-angle a whose surface radius is R sits with
        its centre at R / tan(a) - rho / sin(a) below the surface (negative = above)."""
        a = self.half_angle
        r_top = self.countersink_diameter / 2
        return -(r_top / math.tan(a) - tip_radius / math.sin(a))

    def seated_tip_center(self, tip_radius: float) -> np.ndarray:
        """World position [m] of the tip centre when seated in the countersink."""
        return self.center + self.axis * self.seat_depth(tip_radius)

    def check_tip(self, tip_radius: float) -> None:
        """The tip must touch the cone (not the bore edge, not the surface edge)."""
        r_contact = tip_radius * math.cos(self.half_angle)
        if not (self.diameter / 2 < r_contact < self.countersink_diameter / 2):
            raise ConfigError(
                f"hole '{self.name}': a tip of radius {tip_radius} m touches the cone at radius "
                f"{r_contact:.4f} m, outside the countersink [{self.diameter / 2:.4f}, "
                f"{self.countersink_diameter / 2:.4f}] m; change diameter or countersink_diameter"
            )


@dataclass(frozen=True)
class Obstacle:
    type: str  # one of OBSTACLE_TYPES
    name: str
    tag: str = ""
    point: np.ndarray | None = None  # plane
    normal: np.ndarray | None = None  # plane, unit, towards the free side
    center: np.ndarray | None = None  # box
    size: np.ndarray | None = None  # box, full extents [m]
    rotation: np.ndarray | None = None  # box, box_to_world
    p0: np.ndarray | None = None  # capsule
    p1: np.ndarray | None = None  # capsule
    radius: float = 0.0  # capsule


@dataclass(frozen=True)
class Table:
    height: float  # [m] z of the top face
    center: np.ndarray  # (2,) [m]
    size: np.ndarray  # (2,) [m]
    thickness: float = 0.05  # [m]


@dataclass(frozen=True)
class Scene:
    name: str
    holes: tuple[Hole, ...]
    obstacles: tuple[Obstacle, ...] = ()
    table: Table | None = None
    start_q: np.ndarray | None = None
    source: str = ""
    extras: dict = field(default_factory=dict)
    # run-configuration sections of the scene file (``mpc``, ``world``, ``sensor``, ``timing``), raw: checked and
    # applied by deburr.scenarios.config.RunConfig.with_overrides
    run_config: dict = field(default_factory=dict)

    def hole(self, name_or_index: str | int) -> Hole:
        if isinstance(name_or_index, int):
            return self.holes[name_or_index]
        for h in self.holes:
            if h.name == name_or_index:
                return h
        raise ConfigError(f"scene '{self.name}': no hole '{name_or_index}', have {[h.name for h in self.holes]}")

    def transformed(self, rotation: np.ndarray, translation: np.ndarray, pivot: np.ndarray | None = None) -> "Scene":
        """The scene moved rigidly: x -> R (x - pivot) + pivot + t (holes, obstacles; the table
        and the start configuration stay). Models a workpiece placed with a pose error."""
        R = np.asarray(rotation, float)
        t = np.asarray(translation, float)
        c = np.zeros(3) if pivot is None else np.asarray(pivot, float)

        def pt(x):
            return None if x is None else R @ (x - c) + c + t

        def vec(x):
            return None if x is None else R @ x

        holes = tuple(replace(h, center=pt(h.center), axis=vec(h.axis)) for h in self.holes)
        obstacles = tuple(
            replace(o, point=pt(o.point), normal=vec(o.normal), center=pt(o.center), p0=pt(o.p0), p1=pt(o.p1),
                    rotation=None if o.rotation is None else R @ o.rotation)
            for o in self.obstacles
        )
        return replace(self, holes=holes, obstacles=obstacles)

    def without_tag(self, tag: str) -> "Scene":
        """The same scene with every obstacle tagged ``tag`` removed."""
        return replace(self, obstacles=tuple(o for o in self.obstacles if o.tag != tag))


# ---------------------------------------------------------------------------------------------
# loading and validation


RUN_CONFIG_SECTIONS = ("mpc", "world", "sensor", "timing")  # run-configuration sections a scene may carry


class _Ctx:
    def __init__(self, where: str):
        self.where = where

    def fail(self, field_name: str, msg: str):
        raise ConfigError(f"{self.where}: field '{field_name}' {msg}")

    def mapping(self, raw: Any, field_name: str, allowed: dict[str, bool]) -> dict:
        """Check a mapping's keys; ``allowed`` maps key -> required."""
        if not isinstance(raw, dict):
            self.fail(field_name, f"must be a mapping, got {type(raw).__name__}")
        for k in raw:
            if k not in allowed:
                self.fail(f"{field_name}.{k}" if field_name else k, f"is unknown; allowed: {sorted(allowed)}")
        for k, req in allowed.items():
            if req and k not in raw:
                self.fail(f"{field_name}.{k}" if field_name else k, "is required")
        return raw

    def vec(self, raw: Any, field_name: str, n: int, unit: bool = False) -> np.ndarray:
        try:
            v = np.asarray(raw, dtype=float)
        except (TypeError, ValueError):
            self.fail(field_name, f"must be a list of {n} numbers, got {raw!r}")
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            self.fail(field_name, f"must be a list of {n} finite numbers, got {raw!r}")
        if unit:
            norm = np.linalg.norm(v)
            if norm < 1e-9:
                self.fail(field_name, "must be a non-zero vector")
            v = v / norm
        return v

    def num(self, raw: Any, field_name: str, lo: float, hi: float) -> float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
            self.fail(field_name, f"must be a number in ({lo}, {hi}), got {raw!r}")
        if not lo < raw < hi:
            self.fail(field_name, f"must be in ({lo}, {hi}), got {raw!r}")
        return float(raw)

    def name(self, raw: Any, field_name: str) -> str:
        if not isinstance(raw, str) or not raw or not raw.replace("_", "").replace("-", "").isalnum():
            self.fail(field_name, f"must be a non-empty name of letters, digits, '_' or '-', got {raw!r}")
        return raw


def _parse_hole(ctx: _Ctx, raw: Any, i: int) -> Hole:
    f = f"holes[{i}]"
    ctx.mapping(
        raw,
        f,
        {
            "name": True,
            "center": True,
            "axis": True,
            "diameter": False,
            "countersink_angle_deg": False,
            "countersink_diameter": False,
            "plate_size": False,
            "plate_thickness": False,
        },
    )
    kw: dict[str, Any] = {
        "name": ctx.name(raw["name"], f"{f}.name"),
        "center": ctx.vec(raw["center"], f"{f}.center", 3),
        "axis": ctx.vec(raw["axis"], f"{f}.axis", 3, unit=True),
    }
    ranges = {
        "diameter": (0.0, 0.05),
        "countersink_angle_deg": (30.0, 170.0),
        "countersink_diameter": (0.0, 0.08),
        "plate_size": (0.0, 1.0),
        "plate_thickness": (0.0, 0.2),
    }
    for k, (lo, hi) in ranges.items():
        if k in raw:
            kw[k] = ctx.num(raw[k], f"{f}.{k}", lo, hi)
    hole = Hole(**kw)
    if hole.countersink_diameter <= hole.diameter:
        ctx.fail(f"{f}.countersink_diameter", f"must exceed diameter ({hole.diameter})")
    if hole.plate_size <= hole.countersink_diameter:
        ctx.fail(f"{f}.plate_size", f"must exceed countersink_diameter ({hole.countersink_diameter})")
    return hole


def _parse_obstacle(ctx: _Ctx, raw: Any, i: int) -> Obstacle:
    f = f"obstacles[{i}]"
    if not isinstance(raw, dict):
        ctx.fail(f, "must be a mapping")
    kind = raw.get("type")
    if kind not in OBSTACLE_TYPES:
        ctx.fail(f"{f}.type", f"must be one of {list(OBSTACLE_TYPES)}, got {kind!r}")
    common = {"type": True, "name": True, "tag": False}
    if kind == "plane":
        ctx.mapping(raw, f, {**common, "point": True, "normal": True})
        extra = {"point": ctx.vec(raw["point"], f"{f}.point", 3), "normal": ctx.vec(raw["normal"], f"{f}.normal", 3, True)}
    elif kind == "box":
        ctx.mapping(raw, f, {**common, "center": True, "size": True, "rpy": False})
        size = ctx.vec(raw["size"], f"{f}.size", 3)
        if np.any(size <= 0):
            ctx.fail(f"{f}.size", f"must be 3 positive extents, got {raw['size']!r}")
        rpy = ctx.vec(raw.get("rpy", [0, 0, 0]), f"{f}.rpy", 3)
        extra = {"center": ctx.vec(raw["center"], f"{f}.center", 3), "size": size, "rotation": pin.rpy.rpyToMatrix(*rpy)}
    else:
        ctx.mapping(raw, f, {**common, "p0": True, "p1": True, "radius": True})
        extra = {
            "p0": ctx.vec(raw["p0"], f"{f}.p0", 3),
            "p1": ctx.vec(raw["p1"], f"{f}.p1", 3),
            "radius": ctx.num(raw["radius"], f"{f}.radius", 0.0, 2.0),
        }
    tag = raw.get("tag", "")
    if not isinstance(tag, str):
        ctx.fail(f"{f}.tag", f"must be a string, got {tag!r}")
    return Obstacle(type=kind, name=ctx.name(raw["name"], f"{f}.name"), tag=tag, **extra)


def parse_scene(raw: Any, where: str = "<scene>") -> Scene:
    ctx = _Ctx(where)
    ctx.mapping(raw, "", {"name": True, "holes": True, "obstacles": False, "table": False, "start_q": False,
                          "extras": False, **{k: False for k in RUN_CONFIG_SECTIONS}})
    name = ctx.name(raw["name"], "name")
    if not isinstance(raw["holes"], list) or not raw["holes"]:
        ctx.fail("holes", "must be a non-empty list of holes")
    holes = tuple(_parse_hole(ctx, h, i) for i, h in enumerate(raw["holes"]))
    obstacles_raw = raw.get("obstacles", []) or []
    if not isinstance(obstacles_raw, list):
        ctx.fail("obstacles", "must be a list")
    obstacles = tuple(_parse_obstacle(ctx, o, i) for i, o in enumerate(obstacles_raw))
    names = [h.name for h in holes] + [o.name for o in obstacles]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        ctx.fail("name", f"must be unique across holes and obstacles; repeated: {dup}")
    table = None
    if raw.get("table") is not None:
        t = ctx.mapping(raw["table"], "table", {"height": True, "center": True, "size": True, "thickness": False})
        table = Table(
            height=ctx.num(t["height"], "table.height", -2.0, 2.0),
            center=ctx.vec(t["center"], "table.center", 2),
            size=ctx.vec(t["size"], "table.size", 2),
            thickness=ctx.num(t.get("thickness", 0.05), "table.thickness", 0.0, 1.0),
        )
    start_q = None
    if raw.get("start_q") is not None:
        start_q = ctx.vec(raw["start_q"], "start_q", 7)
    extras = raw.get("extras", {}) or {}
    if not isinstance(extras, dict):
        ctx.fail("extras", "must be a mapping")
    run_config = {}
    for key in RUN_CONFIG_SECTIONS:
        if raw.get(key) is not None:
            if not isinstance(raw[key], dict):
                ctx.fail(key, "must be a mapping of field: value (its fields are checked when a run starts)")
            run_config[key] = dict(raw[key])
    return Scene(name=name, holes=holes, obstacles=obstacles, table=table, start_q=start_q, source=where,
                 extras=extras, run_config=run_config)


def shipped_scenes() -> list[str]:
    folder = resources.files("deburr.data").joinpath("scenes")
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def load_scene(name_or_path: str | Path) -> Scene:
    """Load a scene by shipped name (``scenario1``, ``workpiece``, ...) or by YAML file path."""
    s = str(name_or_path)
    if s in shipped_scenes():
        text = resources.files("deburr.data").joinpath("scenes", f"{s}.yaml").read_text()
        where = f"{s} (shipped scene)"
    else:
        p = Path(s)
        if not p.is_file():
            raise ConfigError(f"scene '{s}' is neither a shipped scene {shipped_scenes()} nor a readable file")
        text, where = p.read_text(), str(p)
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: not valid YAML ({exc})") from None
    return parse_scene(raw, where)
