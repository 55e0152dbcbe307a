"""``manifest.json``: what produced a run, so that a result can be traced and rerun.

Keys: ``config`` (the resolved :class:`~deburr.scenarios.config.RunConfig`), ``package_version``, ``git_commit``
and ``git_dirty`` (of the checkout the package runs from; null when it is not a git checkout), ``command_line``,
``seed``, ``dependencies`` (name -> version of the main libraries), ``machine``, ``started`` and ``finished`` (UTC,
ISO 8601), plus whatever the caller adds (``extra``).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path

from deburr.scenarios.config import RunConfig

MANIFEST = "manifest.json"
DEPENDENCIES = ("pin", "crocoddyl", "mim-solvers", "mujoco", "coal", "ompl", "torch", "numpy", "scipy")


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _git(*args: str) -> str | None:
    src = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(src), *args], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def provenance() -> dict:
    """Version, commit, command line, dependencies and machine of this process (no configuration)."""
    commit = _git("rev-parse", "HEAD")
    dirty = None
    if commit is not None:
        status = _git("status", "--porcelain", "--untracked-files=no")
        dirty = bool(status) if status is not None else None
    return {
        "package_version": _version("deburr"),
        "git_commit": commit,
        "git_dirty": dirty,
        "command_line": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "dependencies": {name: _version(name) for name in DEPENDENCIES},
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "processor": platform.machine(), "cpus": os.cpu_count()},
    }


def write_manifest(out_dir: str | Path, config: RunConfig, started: str, finished: str | None = None,
                   extra: dict | None = None) -> Path:
    """Write ``out_dir/manifest.json``; returns its path."""
    doc = {"config": config.to_dict(), **provenance(), "seed": config.seed, "started": started,
           "finished": finished or utc_now()}
    doc.update(extra or {})
    path = Path(out_dir) / MANIFEST
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2))
    return path
