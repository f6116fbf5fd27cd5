"""Helpers of the fault suite: the fault study; who holds a store's claims (/proc/locks) and
record snapshots live in study_helpers (the SLURM tests use them too)."""

from __future__ import annotations

from study_helpers import DATA, lock_holders, record_files

__all__ = ["FAULTS", "lock_holders", "record_files"]

FAULTS = DATA / "faults.toml"  # 12 aqs cases, ~0.5 s each on one core
