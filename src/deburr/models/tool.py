"""The deburring tool (force-torque sensor, shaft, spherical tip), described once in data.

The tool is mounted on the Panda flange (``panda_link8``); its z axis is the tool axis and points
away from the flange. Two frames matter:

* ``ft_sensor``: the force-torque sensor's measurement frame (between the mount half and the tool half
  of the sensor);
* ``tool_tip``: the centre of the spherical tip, where the contact force is modelled.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from deburr.models.errors import ConfigError


@dataclass(frozen=True)
class ToolSpec:
    mount_radius: float = 0.0225  # [m]
    mount_length: float = 0.008  # [m]
    mount_mass: float = 0.045  # [kg]
    sensor_offset: float = 0.008  # [m] flange -> measurement frame along the tool axis
    body_radius: float = 0.0225  # [m]
    body_length: float = 0.008  # [m]
    body_mass: float = 0.045  # [kg]
    shaft_radius: float = 0.006  # [m]
    shaft_length: float = 0.10  # [m] measurement frame -> tip centre
    shaft_mass: float = 0.06  # [kg]
    tip_radius: float = 0.005  # [m]
    tip_mass: float = 0.004  # [kg]

    @property
    def tip_offset(self) -> float:
        """Flange -> tip centre distance along the tool axis [m]."""
        return self.sensor_offset + self.shaft_length

    @property
    def mass_below_sensor(self) -> float:
        """Mass carried by the sensor (measured as gravity load) [kg]."""
        return self.body_mass + self.shaft_mass + self.tip_mass

    def com_below_sensor(self) -> np.ndarray:
        """Centre of mass of the part below the measurement frame, in the ft_sensor frame [m]."""
        z = (
            self.body_mass * self.body_length / 2
            + self.shaft_mass * self.shaft_length / 2
            + self.tip_mass * self.shaft_length
        ) / self.mass_below_sensor
        return np.array([0.0, 0.0, z])


_SECTIONS = {
    "mount": {"radius": "mount_radius", "length": "mount_length", "mass": "mount_mass"},
    "sensor": {"offset": "sensor_offset"},
    "tool": {
        "body_radius": "body_radius",
        "body_length": "body_length",
        "body_mass": "body_mass",
        "shaft_radius": "shaft_radius",
        "shaft_length": "shaft_length",
        "shaft_mass": "shaft_mass",
        "tip_radius": "tip_radius",
        "tip_mass": "tip_mass",
    },
}


def load_tool(path: str | Path | None = None) -> ToolSpec:
    """Load a tool description; the shipped one when ``path`` is None."""
    if path is None:
        text = resources.files("deburr.data").joinpath("tool.yaml").read_text()
        where = "tool.yaml (shipped)"
    else:
        where = str(path)
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ConfigError(f"{where}: cannot read tool file ({exc.strerror})") from None
    try:
        raw = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: not valid YAML ({exc})") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a mapping with sections {sorted(_SECTIONS)}")
    values = {}
    for section, body in raw.items():
        if section not in _SECTIONS:
            raise ConfigError(f"{where}: unknown section '{section}', allowed: {sorted(_SECTIONS)}")
        if not isinstance(body, dict):
            raise ConfigError(f"{where}: section '{section}' must be a mapping")
        for key, value in body.items():
            if key not in _SECTIONS[section]:
                raise ConfigError(
                    f"{where}: unknown field '{section}.{key}', allowed: {sorted(_SECTIONS[section])}"
                )
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
                raise ConfigError(f"{where}: field '{section}.{key}' must be a positive number, got {value!r}")
            values[_SECTIONS[section][key]] = float(value)
    known = {f.name for f in fields(ToolSpec)}
    assert set(values) <= known
    spec = ToolSpec(**values)
    if spec.shaft_length <= spec.body_length + spec.tip_radius:
        raise ConfigError(f"{where}: field 'tool.shaft_length' must exceed body_length + tip_radius")
    return spec
