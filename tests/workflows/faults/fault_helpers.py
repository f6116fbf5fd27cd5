"""Helpers of the fault suite: who holds a store's claims (/proc/locks), record snapshots."""

from __future__ import annotations

import os
from pathlib import Path

from study_helpers import DATA

FAULTS = DATA / "faults.toml"  # 12 aqs cases, ~0.5 s each on one core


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
