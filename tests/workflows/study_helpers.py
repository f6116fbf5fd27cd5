"""Helpers of the workflows study tests: the tiny study, study text, the CLI in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

DATA = Path(__file__).parent / "data"
TINY = DATA / "tiny.toml"
REPO = Path(__file__).resolve().parents[2]

# the [protocol] settings of BASE (tests swap them for another protocol's)
TILT_SETTINGS = 'mode = "ramp"\nrate = 0.2'
# a minimal valid tilt study (tiny scene); tests append tables or use --set
BASE = """
[study]
name = "t"
protocol = "tilt"
[scene]
width = 10.0
height = 6.0
n_elements = 40
preparation = "lattice"
[protocol]
mode = "ramp"
rate = 0.2
"""
# a small collapse (the export and animation tests): windows at t = 4 and 10, 2 long, sampled
# every 0.5
COLLAPSE = BASE.replace('"tilt"', '"collapse"').replace(
    "width = 10.0", "width = 24.0\ninner_width = 6.0").replace(
    'mode = "ramp"\nrate = 0.2',
    "duration = 40.0\nsample_every = 2.0\nwindows = [4.0, 10.0]\nwindow_length = 2.0\n"
    "window_every = 0.5") + "\n[grid]\naspect = [2]\n"


def write_study(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    """Write a study file into tmp_path and return its path."""
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def cli_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra or {})
    return env


def repose_cli(*args: str, cwd: Path | None = None, timeout: float = 300) -> (
        subprocess.CompletedProcess):
    """Run ``python -m workflows.cli ARGS`` in a subprocess; return the completed process."""
    return subprocess.run(
        [sys.executable, "-m", "workflows.cli", *args], cwd=cwd or REPO, env=cli_env(),
        capture_output=True, text=True, timeout=timeout,
    )


def timing_free(ds):
    """An archive without its wall-clock variables (units 's') and global attributes
    (provenance: times, host): what must be identical between two runs of the same study."""
    drop = [v for v in ds.data_vars if ds[v].attrs.get("units") == "s"]
    out = ds.drop_vars(drop)
    out.attrs = {}
    return out
