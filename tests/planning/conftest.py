import pytest

from deburr.models.scene import parse_scene


@pytest.fixture(scope="session")
def wall_scene():
    """One accessible hole on a low table and a thin wall (1 cm) between the start and the hole."""
    return parse_scene({
        "name": "wall",
        "holes": [{"name": "h1", "center": [0.5, 0.35, 0.05], "axis": [0, 0, 1]}],
        "obstacles": [
            {"type": "plane", "name": "floor", "point": [0, 0, 0.0], "normal": [0, 0, 1]},
            {"type": "box", "name": "wall", "center": [0.5, 0.15, 0.3], "size": [0.5, 0.01, 0.6]},
        ],
    }, "wall scene")
