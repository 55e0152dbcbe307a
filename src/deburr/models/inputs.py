"""Checks of command-line input made before any work: numbers finite and in range, output paths writable,
output folders empty (or a previous run's, replaced on request).

Every failure is a :class:`~deburr.models.errors.ConfigError` (or, for the argparse types, an
``argparse.ArgumentTypeError``) whose one-line message names the flag and the value.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import tempfile
from pathlib import Path

from deburr.models.errors import ConfigError

# a folder holding this file was written by a deburr command (see deburr.scenarios.manifest)
RUN_MARKER = "manifest.json"


def _number(text: str, kind):
    try:
        x = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                         f"got {text!r}") from None
    if kind is float and not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return x


def finite_float(text: str) -> float:
    return _number(text, float)


def positive_float(text: str) -> float:
    x = _number(text, float)
    if x <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return x


def nonneg_float(text: str) -> float:
    x = _number(text, float)
    if x < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return x


def positive_int(text: str) -> int:
    x = _number(text, int)
    if x < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return x


def nonneg_int(text: str) -> int:
    x = _number(text, int)
    if x < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return x


def seed_int(text: str) -> int:
    x = _number(text, int)
    if not 0 <= x < 2 ** 32:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2^32), got {text!r}")
    return x


def check_writable_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """Create ``path`` (and its parents) if needed and make sure a file can be written into it."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} '{p}' exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".write_check.", dir=p)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise ConfigError(f"{what} '{p}' is not writable ({exc.strerror or exc})") from None
    return p


def check_writable_file(path: str | os.PathLike, what: str = "--json") -> Path:
    """Make sure ``path`` can be written (its folder created if needed) without writing it."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} '{p}' is a folder, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    check_writable_dir(parent, f"{what} folder")
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigError(f"{what} '{p}' is not writable")
    return p


def prepare_out_dir(path: str | os.PathLike, overwrite: bool, what: str = "--out") -> Path:
    """The output folder of a run, checked before any work: writable, and empty.

    A non-empty folder is refused unless ``overwrite``; then it must be a previous deburr run's (it holds
    ``manifest.json``) and its contents are removed, so that no report shows another run's files. A
    folder that does not look like a run is never emptied."""
    p = Path(path)
    if p.is_dir() and any(p.iterdir()):
        if not overwrite:
            raise ConfigError(f"{what} '{p}' is not empty (another run's files would mix with this one's); "
                              "give a new folder or --overwrite")
        if not (p / RUN_MARKER).is_file():
            raise ConfigError(f"{what} '{p}' is not empty and holds no {RUN_MARKER} (not a deburr run); "
                              "it is not emptied, give a new folder")
        for child in p.iterdir():
            try:
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child)
                else:
                    child.unlink()
            except OSError as exc:
                raise ConfigError(f"{what} '{p}': cannot remove the old '{child.name}' ({exc.strerror or exc})") \
                    from None
    return check_writable_dir(p, what)
