"""Helpers of the fault suite: who holds a store's claims (/proc/locks), record snapshots, a real
dask scheduler and worker, read-only folders (for root too)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from study_helpers import DATA

from workflows.execution.store import Store

FAULTS = DATA / "faults.toml"  # 12 aqs cases, ~0.5 s each on one core


def lock_holders(store: Path) -> dict[str, set[int]]:
    """Lock file stem (case or stage id) -> pids holding its flock now in a store's locks
    folder (none when it has none), from /proc/locks.

    A line reads ``1: FLOCK  ADVISORY  WRITE 1234 00:2f:56789 0 EOF`` (the holder's pid, then
    device major:minor in hex and the inode); waiters are marked ``->`` and left out.
    """
    by_inode: dict[tuple[int, int, int], str] = {}
    for p in Store.at(store).locks_dir.glob("*.lock"):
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
    for p in Store.at(store).record_files():
        st = p.stat()
        out[p.name] = (st.st_ino, st.st_mtime_ns, p.read_bytes())
    return out


def free_port() -> int:
    """A TCP port on loopback that nothing listens on now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class DaskCluster:
    """A real ``dask scheduler`` and one ``dask worker`` (one process, one thread), each in its
    own session, so a test can kill the scheduler by its pid; ``stop()`` ends both groups."""

    def __init__(self, log_dir: Path) -> None:
        import subprocess
        import sys
        import time

        from study_helpers import REPO, cli_env

        self.address = f"tcp://127.0.0.1:{free_port()}"
        env = cli_env({"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
        self.logs = {name: open(Path(log_dir) / f"{name}.log", "w")
                     for name in ("scheduler", "worker")}
        self.scheduler = subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port",
             self.address.rsplit(":", 1)[1], "--no-dashboard"], cwd=REPO, env=env,
            stdout=self.logs["scheduler"], stderr=subprocess.STDOUT, start_new_session=True)
        self.worker = subprocess.Popen(
            [sys.executable, "-m", "dask", "worker", self.address, "--nworkers", "1",
             "--nthreads", "1", "--no-dashboard", "--death-timeout", "60"], cwd=REPO, env=env,
            stdout=self.logs["worker"], stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # the worker has registered with the scheduler
            if "Registered to" in (Path(log_dir) / "worker.log").read_text():
                return
            if self.scheduler.poll() is not None or self.worker.poll() is not None:
                break
            time.sleep(0.1)
        self.stop()
        raise RuntimeError("the dask scheduler and worker did not start: "
                           + (Path(log_dir) / "scheduler.log").read_text()[-2000:]
                           + (Path(log_dir) / "worker.log").read_text()[-2000:])

    def kill_scheduler(self) -> None:
        import signal

        os.kill(self.scheduler.pid, signal.SIGKILL)
        self.scheduler.wait(timeout=30)

    def stop(self) -> None:
        import signal

        for proc in (self.worker, self.scheduler):
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)  # the group this test started
                except ProcessLookupError:
                    pass
                proc.wait(timeout=30)
        for f in self.logs.values():
            f.close()


@contextlib.contextmanager
def read_only(folder: Path) -> Iterator[Path]:
    """``folder`` made read-only for everyone, root included: bind-mounted read-only onto
    itself (chmod does not stop root, which the test suite runs as). Skips the test where this
    process may not mount."""
    import subprocess

    import pytest

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "--bind", str(folder), str(folder)], capture_output=True,
                       text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot bind-mount here ({r.stderr.strip()}): no read-only folder for "
                    "root without it")
    try:
        r = subprocess.run(["mount", "-o", "remount,ro,bind", str(folder)], capture_output=True,
                           text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot remount read-only here ({r.stderr.strip()})")
        probe = folder / ".probe"
        try:
            probe.touch()
        except OSError:
            pass
        else:
            probe.unlink()
            pytest.skip("a read-only bind mount is writable here")
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)
