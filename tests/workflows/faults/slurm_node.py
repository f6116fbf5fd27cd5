"""A real single-node SLURM for the tests: munged, slurmctld and slurmd from a temporary folder.

``SlurmNode(root).start()`` writes a munge key and a ``slurm.conf`` into ``root``, starts
``munged`` on its own socket there (not the system's /run/munge) and ``slurmctld -D`` and
``slurmd -D`` on free loopback ports, and waits until the node is idle; ``env()`` is the
environment under which ``sbatch``, ``squeue``, ``scancel`` and dask-jobqueue reach it
(``SLURM_CONF``); ``stop()`` ends the three daemons by their PIDs (SIGTERM, then SIGKILL) and
cancels whatever jobs are left first. Nothing outside ``root`` is written, so it runs beside a
system SLURM or another test's.

Needs Debian's ``slurm-wlm`` and ``munge`` (``.ci/run`` installs them) and root (slurmd runs jobs
as their submitter and ``SlurmUser=root``); ``unavailable()`` says why it cannot run here.

Configuration (found on these machines, without systemd): ``ProctrackType=proctrack/linuxproc``
and ``TaskPlugin=task/none`` (no cgroups), ``SelectType=select/cons_tres`` with
``CR_Core_Memory`` (a job gets the cores and memory it asks for), accounting off,
``MailProg=/bin/true``, one node named as ``hostname -s`` at 127.0.0.1 with 2 CPUs and a
``RealMemory`` well below the machine's.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

DAEMONS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "scancel", "sinfo", "mungekey")
CPUS = 2
REAL_MEMORY_MB = 4000  # [MiB] well below this machine's 24 GiB: the node registers as valid
START_TIMEOUT = 60.0  # [s] until the node is idle (about 1 s on a quiet machine)


def unavailable() -> str:
    """Why a single-node SLURM cannot run here ('' when it can)."""
    missing = [d for d in DAEMONS if shutil.which(d) is None
               and not Path("/usr/sbin", d).exists()]
    if missing:
        return (f"{', '.join(missing)} not found: install Debian's slurm-wlm and munge "
                "(.ci/run does: apt-get install slurm-wlm munge)")
    if os.geteuid() != 0:
        return "a single-node SLURM needs root (SlurmUser=root, slurmd runs the jobs)"
    return ""


def _exe(name: str) -> str:
    return shutil.which(name) or str(Path("/usr/sbin", name))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class SlurmNode:
    """munged + slurmctld + slurmd of one node, all state under ``root``."""

    def __init__(self, root: Path, partition: str = "repose"):
        self.root = Path(root)
        self.partition = partition
        self.node = socket.gethostname().split(".")[0]
        self.conf = self.root / "slurm.conf"
        self.procs: dict[str, subprocess.Popen] = {}

    def env(self) -> dict[str, str]:
        """This process's environment with ``SLURM_CONF`` pointing at this node's conf."""
        env = dict(os.environ)
        env["SLURM_CONF"] = str(self.conf)
        return env

    def _write_conf(self) -> None:
        r = self.root
        for d in ("state", "spool", "log"):
            (r / d).mkdir(exist_ok=True)
        ctld_port, slurmd_port = _free_port(), _free_port()
        self.conf.write_text(f"""\
ClusterName=repose-test
SlurmctldHost={self.node}(127.0.0.1)
SlurmctldPort={ctld_port}
SlurmdPort={slurmd_port}
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket={r / "munge.socket"}
StateSaveLocation={r / "state"}
SlurmdSpoolDir={r / "spool"}
SlurmctldPidFile={r / "slurmctld.pid"}
SlurmdPidFile={r / "slurmd.pid"}
SlurmctldLogFile={r / "log" / "slurmctld.log"}
SlurmdLogFile={r / "log" / "slurmd.log"}
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
MpiDefault=none
MailProg=/bin/true
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
KillWait=5
MinJobAge=30
NodeName={self.node} NodeAddr=127.0.0.1 CPUs={CPUS} RealMemory={REAL_MEMORY_MB} State=UNKNOWN
PartitionName={self.partition} Nodes={self.node} Default=YES MaxTime=INFINITE State=UP
""")

    def _spawn(self, name: str, *args: str) -> None:
        log = open(self.root / "log" / f"{name}.out", "wb")  # the daemon's (it keeps a copy)
        self.procs[name] = subprocess.Popen(
            [_exe(name), *args], stdout=log, stderr=subprocess.STDOUT, env=self.env(),
            start_new_session=True)  # a terminal's Ctrl-C does not reach the daemons
        log.close()

    def start(self) -> SlurmNode:
        """Start the three daemons and wait for the node to be idle.

        Raises:
            RuntimeError: a daemon exited or the node was not idle in ``START_TIMEOUT``,
                with the tail of its log.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        os.chmod(self.root, 0o755)  # munged: the socket folder open to all, writable by root only
        self._write_conf()
        key = self.root / "munge.key"
        subprocess.run([_exe("mungekey"), "--create", f"--keyfile={key}"], check=True,
                       capture_output=True)
        self._spawn("munged", "--foreground", f"--socket={self.root / 'munge.socket'}",
                    f"--key-file={key}", f"--pid-file={self.root / 'munged.pid'}",
                    f"--log-file={self.root / 'log' / 'munged.log'}",
                    f"--seed-file={self.root / 'munged.seed'}")
        self._wait(lambda: (self.root / "munge.socket").exists(), "munged")
        self._spawn("slurmctld", "-D", "-i", "-f", str(self.conf))
        self._spawn("slurmd", "-D", "-N", self.node, "-f", str(self.conf))
        self._wait(self._idle, "the node to be idle")
        return self

    def _idle(self) -> bool:
        out = subprocess.run([_exe("sinfo"), "-h", "-N", "-o", "%T"], env=self.env(),
                             capture_output=True, text=True)
        return out.returncode == 0 and out.stdout.strip() == "idle"

    def _wait(self, ready, what: str) -> None:
        t_end = time.monotonic() + START_TIMEOUT
        while not ready():
            for name, p in self.procs.items():
                if p.poll() is not None:
                    raise RuntimeError(f"{name} exited ({p.returncode}) waiting for {what}: "
                                       + self.log_tail(name))
            if time.monotonic() > t_end:
                raise RuntimeError(f"waited {START_TIMEOUT:g} s for {what}: "
                                   + self.log_tail("slurmctld") + self.log_tail("slurmd"))
            time.sleep(0.2)

    def log_tail(self, name: str, n: int = 15) -> str:
        """The last lines of a daemon's log (its own log file, else its captured output)."""
        for p in (self.root / "log" / f"{name}.log", self.root / "log" / f"{name}.out"):
            if p.exists() and p.stat().st_size:
                return f"\n--- {p} ---\n" + "\n".join(p.read_text(errors="replace")
                                                     .splitlines()[-n:])
        return ""

    def jobs(self, states: str = "all") -> list[tuple[str, str]]:
        """(job id, state) of this node's jobs, e.g. ('12', 'RUNNING')."""
        out = subprocess.run([_exe("squeue"), "-h", "-t", states, "-o", "%i %T"],
                             env=self.env(), capture_output=True, text=True, check=True)
        return [tuple(line.split()) for line in out.stdout.splitlines() if line.strip()]

    def scancel(self, job_id: str) -> None:
        subprocess.run([_exe("scancel"), job_id], env=self.env(), check=True,
                       capture_output=True)

    def stop(self) -> None:
        """Cancel the jobs left, then end slurmd, slurmctld and munged by their PIDs."""
        if "slurmctld" in self.procs and self.procs["slurmctld"].poll() is None:
            subprocess.run([_exe("scancel"), "--full", "--user", "root"], env=self.env(),
                           capture_output=True)
            t_end = time.monotonic() + 15
            while time.monotonic() < t_end:
                try:
                    if not self.jobs("pending,running,suspended,completing"):
                        break
                except subprocess.CalledProcessError:
                    break
                time.sleep(0.3)
        for name in ("slurmd", "slurmctld", "munged"):
            p = self.procs.get(name)
            if p is None or p.poll() is not None:
                continue
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=15)
