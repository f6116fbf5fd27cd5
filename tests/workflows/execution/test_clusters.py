"""What ``repose run --cluster KIND`` asks of dask-jobqueue, without a batch system: the site's
settings from dask's configuration, repose's additions (one single-thread worker per core,
lifetimes below the walltime, one Numba thread), the jobs' bounds, the job script of
``--dry-run`` (the one the cluster itself would submit), and the refusals made before any job."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import dask
import pytest
from study_helpers import REPO, TINY, cli_env, repose_cli

from workflows.execution import clusters
from workflows.execution.clusters import BatchCluster, plan, walltime_seconds
from workflows.execution.errors import RunError
from workflows.execution.execute import WORKER_ENV
from workflows.execution.store import Store

# dask-jobqueue's defaults loaded before any dask.config.set: leaving a set that began before
# they were loaded drops them with everything else it did not find
clusters._jobqueue()
SITE = {"cores": 2, "memory": "4GB", "walltime": "01:00:00", "queue": "short",
        "account": "granular"}


@pytest.fixture
def site():
    # key by key: a whole 'jobqueue.slurm' would replace dask-jobqueue's defaults
    with dask.config.set({f"jobqueue.slurm.{k}": v for k, v in SITE.items()}):
        yield


@pytest.mark.parametrize(("kind", "text", "seconds"), [
    ("slurm", "30", 1800), ("slurm", "10:30", 630), ("slurm", "01:00:00", 3600),
    ("slurm", "2-12", 2 * 86400 + 12 * 3600), ("slurm", "1-00:30", 86400 + 1800),
    ("slurm", "1-01:02:03", 86400 + 3723), ("pbs", "90", 90), ("pbs", "02:00:00", 7200),
    ("sge", "01:30", 90), ("lsf", "45", 2700), ("lsf", "2:30", 9000),
])
def test_walltime_in_each_batch_systems_format(kind, text, seconds):
    assert walltime_seconds(kind, text) == seconds


@pytest.mark.parametrize(("kind", "text"), [("slurm", "1h"), ("pbs", "1-00:00:00"),
                                            ("lsf", "1:00:00"), ("slurm", "x-01")])
def test_a_walltime_in_another_format_is_refused_naming_the_key(kind, text):
    with pytest.raises(RunError, match=rf"jobqueue\.{kind}\.walltime = '{text}': allowed: "):
        walltime_seconds(kind, text)


@pytest.mark.parametrize("walltime", [60.0, 1800.0, 3600.0, 86400.0])
def test_every_worker_retires_before_the_walltime_with_time_to_spare(walltime):
    life, stagger, deadline = clusters.lifetime(walltime)
    # each worker stops taking cases at life ± stagger: the latest leaves the end of the
    # walltime free (start-up, the last case, handing over), the earliest uses most of it;
    # it leaves by the deadline, before the batch system would kill it
    margin = min(0.1 * walltime, 300.0)
    assert walltime - (life + stagger) == pytest.approx(margin)
    assert 0 < stagger and life - stagger >= 0.8 * walltime
    assert life + stagger < deadline == pytest.approx(walltime - margin / 2)


def test_repose_adds_one_thread_per_worker_lifetimes_and_the_numba_env(site):
    jobs = plan(BatchCluster("slurm"), n_cases=7)
    assert (jobs.min_jobs, jobs.max_jobs) == (0, 4)  # 7 cases on 2 workers per job
    script = jobs.job_script()
    assert "#SBATCH -p short" in script and "#SBATCH -A granular" in script
    assert "#SBATCH -t 01:00:00" in script and "#SBATCH --cpus-per-task=2" in script
    assert "--nthreads 1" in script and "--nworkers 2" in script
    assert "--lifetime" not in script  # repose's Retirement, not distributed's
    assert (jobs.lifetime, jobs.stagger, jobs.deadline) == (3120, 180, 3450)  # 52 ± 3 min
    assert "workers retire from 49.0 min to 55.0 min, leave by 57.5 min" in jobs.describe()
    for k, v in WORKER_ENV.items():
        assert f"export {k}={v}" in script
    assert clusters.PLACEHOLDER_SCHEDULER in script
    assert plan(BatchCluster("slurm", min_jobs=1, max_jobs=2), 100).max_jobs == 2
    assert plan(BatchCluster("slurm", min_jobs=3), 2).min_jobs == 1  # bounded by the study


@pytest.mark.parametrize("args", [["--lifetime", "20m"], ["--lifetime=1h"],
                                  ["--lifetime-stagger", "2m"], ["--lifetime-restart"]])
def test_distributeds_own_lifetime_options_are_refused(site, args):
    with dask.config.set({"jobqueue.slurm.worker-extra-args": args}), \
            pytest.raises(RunError, match=rf"worker-extra-args has {args[0].split('=')[0]}: "
                                          "repose retires its workers itself"):
        plan(BatchCluster("slurm"), 2)
    with dask.config.set({"jobqueue.slurm.worker-extra-args": ["--resources", "x=1"]}):
        assert plan(BatchCluster("slurm"), 2).worker_extra_args == ["--resources", "x=1"]


def test_cores_and_memory_must_be_set():
    with dask.config.set({"jobqueue.pbs.cores": None, "jobqueue.pbs.memory": None}), \
            pytest.raises(RunError, match=r"jobqueue\.pbs\.cores and jobqueue\.pbs\.memory "
                                          r"must be set .* DASK_JOBQUEUE__PBS__CORES=4"):
        plan(BatchCluster("pbs"), 3)


@pytest.mark.cluster  # starts the run's dask scheduler (in this process; no job submitted)
def test_the_dry_run_script_is_the_one_the_cluster_submits(site):
    jobs = plan(BatchCluster("slurm"), 5)
    with dask.config.set({"jobqueue.slurm.scheduler-options": {
            "host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"}}):
        cluster = jobs.start(worker_retries=2)
    try:
        real = cluster.job_script().replace(cluster.scheduler_address,
                                            clusters.PLACEHOLDER_SCHEDULER)
        assert real == jobs.job_script()
        assert cluster.scheduler.allowed_failures == 2
        assert cluster.workers == {}  # nothing submitted before a task asks for a worker
    finally:
        cluster.close()


@pytest.mark.parametrize("where", ["/tmp/x/store", "/var/tmp/store", "/dev/shm/store"])
def test_a_store_in_a_node_local_folder_is_refused(where, tmp_path):
    with pytest.raises(RunError, match=rf"--store {where}: under /.* each node of a cluster "
                                       "has its own of.*--shared-store"):
        clusters.check_store(where, BatchCluster("sge"))
    clusters.check_store(where, BatchCluster("sge", shared_store=True))


def test_a_store_on_tmpfs_or_under_tmpdir_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(clusters, "NODE_LOCAL_DIRS", ())  # the file system type alone
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    with pytest.raises(RunError, match=f"under {tmp_path}"):
        clusters.check_store(tmp_path / "store", BatchCluster("slurm"))
    monkeypatch.delenv("TMPDIR")
    assert clusters._mount(REPO)[1] not in clusters.NODE_LOCAL_FS
    clusters.check_store(REPO / "store", BatchCluster("slurm"))  # the checkout's disk: allowed
    if clusters._mount(Path("/dev/shm"))[1] != "tmpfs":
        pytest.skip("/dev/shm is not a tmpfs here")
    with pytest.raises(RunError, match=r"on tmpfs \(/dev/shm\), this node's memory"):
        clusters.check_store("/dev/shm/repose-store", BatchCluster("slurm"))


def test_cli_dry_run_prints_the_job_script_and_submits_nothing(tmp_path):
    env = {"DASK_JOBQUEUE__PBS__CORES": "4", "DASK_JOBQUEUE__PBS__MEMORY": "16GB",
           "DASK_JOBQUEUE__PBS__WALLTIME": "02:00:00", "DASK_JOBQUEUE__PBS__QUEUE": "workq",
           "PATH": "/usr/bin:/bin"}  # no qsub anywhere: nothing can be submitted
    r = subprocess.run([sys.executable, "-m", "workflows.cli", "run", str(TINY), "-o",
                        str(tmp_path / "a.nc"), "--cluster", "pbs", "--dry-run",
                        "--store", str(tmp_path / "s"), "--shared-store"],
                       env=cli_env(env), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "study tiny: 4 cases, 0 already in" in r.stdout
    assert "would run on PBSCluster (dask-jobqueue): 0 to 1 jobs" in r.stdout, r.stdout
    assert "#PBS -q workq" in r.stdout and "#PBS -l walltime=02:00:00" in r.stdout
    assert "--nworkers 4" in r.stdout and "leave by 117.5 min (walltime 02:00:00)" in r.stdout
    assert not (tmp_path / "a.nc").exists() and not Store.at(tmp_path / "s").exists()


def test_cli_dry_run_without_a_batch_cluster_says_where_it_would_run(tmp_path):
    r = repose_cli("run", str(TINY), "-o", str(tmp_path / "a.nc"), "--workers", "2",
                   "--dry-run")
    assert r.returncode == 0, r.stderr
    assert "would run on a LocalCluster of 2 workers (1 thread each); nothing was run" \
        in r.stdout, r.stdout
    assert not (tmp_path / "a.nc").exists() and not (tmp_path / "store").exists()


@pytest.mark.parametrize(("args", "said"), [
    (["--cluster", "slurm", "--workers", "2"], "brings its own workers"),
    (["--cluster", "slurm", "--scheduler", "tcp://127.0.0.1:1"], "brings its own workers"),
    (["--max-jobs", "2"], "--max-jobs needs --cluster"),
    (["--shared-store"], "--shared-store needs --cluster"),
    (["--cluster", "lsf", "--min-jobs", "3", "--max-jobs", "2"], "--max-jobs 2: allowed"),
])
def test_cli_refuses_options_that_do_not_go_together(tmp_path, args, said):
    r = repose_cli("run", str(TINY), "-o", str(tmp_path / "a.nc"), *args)
    assert r.returncode == 1, r.stderr
    assert said in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "a.nc").exists()


def test_probe_worker_reports_what_a_job_sees(tmp_path):
    d = tmp_path / clusters.PROBE_DIR
    d.mkdir()
    (d / "abc.token").write_text("tok")
    seen = clusters.probe_worker(str(tmp_path), "abc")
    assert seen["token"] == "tok" and seen["error"] == ""
    assert (d / "abc.reply").read_text() == "tok"
    assert clusters.probe_worker(str(tmp_path / "elsewhere"), "abc")["token"] == ""
    json.dumps(seen)  # plain data back to the run
