"""Checkpoint I/O: one self-contained ``torch.save`` file, loadable with ``weights_only=True``.

Contents (only tensors, numbers, strings, lists and dicts):
``format``, ``config`` ({"model", "diffusion", "train"} dicts), ``model`` and ``ema`` state dicts,
``optimizer`` state, ``step``, ``rng`` (generator states), ``split`` (train/val file names),
``t_grid`` (mean waypoint times [s]), ``history`` (loss curves), ``data_path``.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from importlib import resources
from pathlib import Path

import torch

from deburr.models.errors import ConfigError

FORMAT = "deburr-prior-v1"


def shipped_checkpoint() -> Path:
    """The prior checkpoint shipped with the package (trained on the workpiece dataset)."""
    return Path(str(resources.files("deburr.data").joinpath("checkpoints", "prior_workpiece.pt")))


class CheckpointError(ConfigError):
    """A checkpoint file is missing, unreadable or not a prior checkpoint; the message names it."""


def save_atomic(obj: dict, path: str | os.PathLike) -> None:
    """Write ``obj`` with torch.save to a temporary file in the same directory, then os.replace."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_checkpoint(path: str | os.PathLike) -> dict:
    """Load a prior checkpoint (weights_only, CPU) and check its format tag."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        with warnings.catch_warnings():  # torch's warnings about an odd pickle are not for the user either
            warnings.simplefilter("ignore")
            ck = torch.load(path, map_location="cpu", weights_only=True)
    except OSError as exc:
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be read ({exc.strerror or exc})") from None
    except Exception:  # noqa: BLE001 - any unpickling failure is a bad file; torch's advice is not for the user
        raise CheckpointError(f"checkpoint {str(path)!r} is corrupt or not a checkpoint (it cannot be unpickled as a "
                              f"{FORMAT} file); train one with `deburr train` or use the shipped one") from None
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a {FORMAT} file")
    for key in ("config", "model", "ema", "step"):
        if key not in ck:
            raise CheckpointError(f"checkpoint {str(path)!r} lacks entry {key!r}")
    return ck
