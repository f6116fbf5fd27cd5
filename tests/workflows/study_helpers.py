"""Helpers of the workflows study tests: the tiny study, study text, the CLI in a subprocess,
claims held (/proc/locks) and record snapshots."""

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


def lock_holders(lock_dir: Path) -> dict[str, set[int]]:
    """Lock file stem (case or stage id) -> pids holding its flock now, from /proc/locks.

    A line reads ``1: FLOCK  ADVISORY  WRITE 1234 00:2f:56789 0 EOF`` (the holder's pid, then
    device major:minor in hex and the inode); waiters are marked ``->`` and left out.
    """
    by_inode: dict[tuple[int, int, int], str] = {}
    for p in Path(lock_dir).glob("*.lock"):
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        by_inode[(os.major(st.st_dev), os.minor(st.st_dev), st.st_ino)] = p.stem
    out: dict[str, set[int]] = {}
    with open("/proc/locks") as fh:
        for line in fh:
            parts = line.split()
            if "->" in parts or len(parts) < 6 or parts[1] != "FLOCK":
                continue
            pid, dev = int(parts[4]), parts[5].split(":")
            key = (int(dev[0], 16), int(dev[1], 16), int(dev[2]))
            if key in by_inode:
                out.setdefault(by_inode[key], set()).add(pid)
    return out


def record_files(store: Path) -> dict[str, tuple[int, int, bytes]]:
    """Record file name -> (inode, mtime [ns], bytes): a record rewritten changes all three."""
    out = {}
    for p in (Path(store) / "cases").glob("*.json"):
        st = p.stat()
        out[p.name] = (st.st_ino, st.st_mtime_ns, p.read_bytes())
    return out
