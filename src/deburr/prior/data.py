"""Dataset loader for the diffusion prior.

Dataset contract (written by the planner): a dataset path is a directory holding one file per
trajectory, ``traj_XXXXXX.npz`` (written atomically), with arrays

==============  ===========  ====================================================================
key             shape        meaning
==============  ===========  ====================================================================
``q``           (N_wp, 7)    joint waypoints [rad] from the start to the pre-contact configuration
``t``           (N_wp,)      waypoint times [s]
``q0``          (7,)         initial joint configuration [rad]
``v0``          (7,)         initial joint velocity [rad/s]
``target_pos``  (3,)         pre-contact tool-tip position in the robot base frame [m]
``target_rot``  (3, 3)       tool orientation (tool_to_base rotation matrix)
``hole_id``     ()           integer id of the hole
==============  ===========  ====================================================================

plus provenance entries (``seed``, ``planner``, ...) that are ignored here. ``N_wp`` is fixed
within a dataset. Only names matching ``traj_<digits>.npz`` are read, so temporary files of an
atomic writer (and files added while loading) never produce a half-read trajectory: the listing
is a snapshot taken once per call.
"""

from __future__ import annotations

import os
import re
import zipfile
from pathlib import Path

import numpy as np

from deburr.models.errors import ConfigError

N_JOINTS = 7
TRAJ_FILE_RE = re.compile(r"^traj_(\d+)\.npz$")

# key -> expected trailing shape (None: the waypoint axis, checked for consistency)
_REQUIRED: dict[str, tuple] = {
    "q": (None, N_JOINTS),
    "t": (None,),
    "q0": (N_JOINTS,),
    "v0": (N_JOINTS,),
    "target_pos": (3,),
    "target_rot": (3, 3),
    "hole_id": (),
}


class DatasetError(ConfigError):
    """A dataset directory or one of its files is malformed; the message names the path and key."""


def list_trajectory_files(path: str | os.PathLike) -> list[Path]:
    """Sorted snapshot of the ``traj_XXXXXX.npz`` files in dataset directory ``path``."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"dataset path {str(root)!r} is not a directory")
    files = [p for p in root.iterdir() if TRAJ_FILE_RE.match(p.name) and p.is_file()]
    return sorted(files, key=lambda p: (int(TRAJ_FILE_RE.match(p.name).group(1)), p.name))


def load_trajectory(file: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate one trajectory file; returns the required arrays (float64, hole_id int)."""
    file = Path(file)
    try:
        with np.load(file, allow_pickle=False) as npz:
            keys = set(npz.files)
            out = {}
            for key, shape in _REQUIRED.items():
                if key not in keys:
                    raise DatasetError(f"{file}: missing key {key!r} (has {sorted(keys)})")
                try:
                    arr = np.asarray(npz[key])
                except ValueError as exc:  # object arrays need pickle, which is refused
                    raise DatasetError(f"{file}: key {key!r} cannot be read: {exc}") from exc
                out[key] = arr
    except DatasetError:
        raise
    except (OSError, zipfile.BadZipFile, EOFError, ValueError) as exc:
        raise DatasetError(f"{file}: not a readable .npz file ({exc})") from exc

    for key, shape in _REQUIRED.items():
        arr = out[key]
        if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
            want = "(" + ", ".join("N_wp" if s is None else str(s) for s in shape) + ")"
            raise DatasetError(f"{file}: key {key!r} has shape {arr.shape}, expected {want}")
        if key == "hole_id":
            if not np.issubdtype(arr.dtype, np.integer):
                raise DatasetError(f"{file}: key 'hole_id' must be an integer, got dtype {arr.dtype}")
            out[key] = np.int64(arr)
            continue
        if not np.issubdtype(arr.dtype, np.number):
            raise DatasetError(f"{file}: key {key!r} must be numeric, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            raise DatasetError(f"{file}: key {key!r} contains non-finite values")
        out[key] = arr
    n_wp = out["q"].shape[0]
    if n_wp < 2:
        raise DatasetError(f"{file}: key 'q' has {n_wp} waypoints, need at least 2")
    if out["t"].shape[0] != n_wp:
        raise DatasetError(f"{file}: key 't' has {out['t'].shape[0]} entries but 'q' has {n_wp} waypoints")
    return out


def load_dataset(path: str | os.PathLike, names: list[str] | None = None) -> dict[str, np.ndarray]:
    """Load every trajectory of dataset directory ``path`` into stacked arrays.

    Returns ``{"q": (N, N_wp, 7), "t": (N, N_wp), "q0": (N, 7), "v0": (N, 7),
    "target_pos": (N, 3), "target_rot": (N, 3, 3), "hole_id": (N,) int64, "names": (N,) str}``.
    ``names`` (file names such as ``traj_000003.npz``) restricts loading to those files, in that
    order; a listed file that is absent raises :class:`DatasetError`.
    """
    root = Path(path)
    if names is None:
        files = list_trajectory_files(root)
    else:
        if not root.is_dir():
            raise DatasetError(f"dataset path {str(root)!r} is not a directory")
        files = [root / n for n in names]
        for f in files:
            if not f.is_file():
                raise DatasetError(f"{f}: trajectory file listed in the checkpoint's split is missing")
    if not files:
        raise DatasetError(f"dataset path {str(root)!r} holds no traj_XXXXXX.npz files")
    trajs = [load_trajectory(f) for f in files]
    n_wp = trajs[0]["q"].shape[0]
    for f, tr in zip(files, trajs):
        if tr["q"].shape[0] != n_wp:
            raise DatasetError(
                f"{f}: key 'q' has {tr['q'].shape[0]} waypoints but {files[0].name} has {n_wp};"
                " N_wp must be fixed within a dataset"
            )
    out = {key: np.stack([tr[key] for tr in trajs]) for key in _REQUIRED}
    out["hole_id"] = out["hole_id"].astype(np.int64)
    out["names"] = np.array([f.name for f in files])
    return out
