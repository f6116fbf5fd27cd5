"""Nothing a user did not name as an output is written, and no input or file of another study
or kind is replaced without --force (issue 24, item 2): ``repose export A.nc … -o A.nc``
replaced the archive by an XYZ file; a different study with the same name replaced a 4-case
archive by a 1-case one; ``run -o precious.nc`` replaced the user's precious.png by its summary
figure."""

from __future__ import annotations

import shutil

import pytest
import xarray as xr
from study_helpers import TINY, repose_cli

from workflows.archive.dataset import open_archive
from workflows.cli.main import main
from workflows.execution import execute
from workflows.execution.store import Store
from workflows.outputs import identify
from workflows.study.loader import load_study

pytestmark = pytest.mark.faults

WHERE = ["--where", "aspect=2", "--where", "seed=1"]


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """The tiny study's 4-case archive, with its store beside it."""
    root = tmp_path_factory.mktemp("overwrites")
    execute.run_study(load_study(TINY), root / "tiny.nc", workers=0, stream=None)
    return root / "tiny.nc"


def _records(store):
    return sorted(p.name for p in Store.at(store).record_files())


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_an_input_is_never_the_output(archive, capsys, force):
    before = archive.read_bytes()
    commands = [
        ["export", str(archive), *WHERE, "-o", str(archive)],  # replaced the archive by XYZ
        ["report", str(archive), "-o", str(archive)],
        ["plot", "history", str(archive), *WHERE, "-o", str(archive)],
    ]
    for cmd in commands:
        assert main([*cmd, *force]) == 1, cmd
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"-o {archive}: is an input of this command" in err[0], err
    assert archive.read_bytes() == before
    # the study file is an input of run, --force or not
    study_copy = archive.parent / "study.toml"
    shutil.copy(TINY, study_copy)
    assert main(["run", str(study_copy), "-o", str(study_copy), "--workers", "0", "-q",
                 *force]) == 1
    assert f"-o {study_copy}: is an input of this command" in capsys.readouterr().err
    assert study_copy.read_bytes() == TINY.read_bytes()


def test_another_study_with_the_same_name_does_not_replace_the_archive(tmp_path, capsys):
    out = tmp_path / "tiny.nc"
    execute.run_study(load_study(TINY), out, workers=0, stream=None)
    before, records = out.read_bytes(), _records(tmp_path / "store")
    other = tmp_path / "elsewhere" / "tiny.toml"  # the same name, another study file
    other.parent.mkdir()
    other.write_text(TINY.read_text().replace("seed = 2", "seed = 1").replace(
        "aspect = [1, 2]", "aspect = [2]"))
    assert main(["run", str(other), "-o", str(out), "--workers", "0", "-q"]) == 1
    err = capsys.readouterr().err
    assert (f"-o {out}: exists and is the archive of study 'tiny' (tilt, {TINY.resolve()}), "
            f"not the archive of study 'tiny' from {other.resolve()}") in err, err
    assert out.read_bytes() == before  # was: the 4-case archive replaced by a 1-case one
    assert _records(tmp_path / "store") == records  # refused before any case ran
    assert main(["run", str(other), "-o", str(out), "--workers", "0", "-q", "--force"]) == 0
    assert open_archive(out).status.size == 1
    # the same study file with fewer seeds is the same study: its archive is replaced
    assert main(["run", str(TINY), "-o", str(out), "--workers", "0", "-q", "--force"]) == 0
    assert main(["run", str(TINY), "-o", str(out), "--workers", "0", "-q",
                 "--set", "grid.seed=1"]) == 0
    assert open_archive(out).status.size == 2


def test_the_summary_figure_does_not_replace_a_users_file(tmp_path):
    precious = tmp_path / "precious.png"
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure()
    fig.add_subplot().plot([0, 1])
    fig.savefig(precious)  # the user's own plot (matplotlib, not repose)
    before = precious.read_bytes()
    r = repose_cli("run", str(TINY), "-o", str(tmp_path / "precious.nc"), "--workers", "0",
                   "-q", timeout=300)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert (f"repose run: the summary figure (beside -o) {precious}: exists and is a PNG that "
            "repose did not write, not a repose summary figure; allowed: a new path, or "
            "--force to replace it") in r.stderr
    assert precious.read_bytes() == before  # was replaced by the summary plot
    assert not (tmp_path / "precious.nc").exists()
    assert not Store.at(tmp_path / "store").exists() or not _records(tmp_path / "store")
    # --force replaces it; the summary figure is then ours and a rerun replaces it quietly
    execute.run_study(load_study(TINY), tmp_path / "precious.nc", workers=0, stream=None)
    assert main(["run", str(TINY), "-o", str(tmp_path / "precious.nc"), "-q", "--force"]) == 0
    assert identify(precious)[0] == "summary"
    assert main(["run", str(TINY), "-o", str(tmp_path / "precious.nc"), "-q"]) == 0


def test_each_kind_replaces_only_its_own_files(archive, tmp_path, capsys):
    user = tmp_path / "user.txt"
    user.write_text("my notes\n")
    outs = {"export": tmp_path / "pile.xyz", "dump": tmp_path / "pile.dump",
            "figure": tmp_path / "h.png", "pdf": tmp_path / "h.pdf",
            "movie": tmp_path / "a.gif", "report": tmp_path / "r.html"}
    store = ["--store", str(archive.parent / "store")]
    commands = {
        "export": ["export", str(archive), *WHERE, "-o", str(outs["export"])],
        "dump": ["export", str(archive), *WHERE, "-o", str(outs["dump"])],
        "figure": ["plot", "history", str(archive), *WHERE, "-o", str(outs["figure"])],
        "pdf": ["plot", "line", str(archive), "--x", "aspect", "--var", "p_d", "-o",
                str(outs["pdf"])],
        "movie": ["animate", str(archive), *WHERE, "--frames", "2", "--every", "1", *store,
                  "-o", str(outs["movie"])],
        "report": ["report", str(archive), "-o", str(outs["report"])],
    }
    kinds = {"export": "export", "dump": "export", "figure": "figure", "pdf": "figure",
             "movie": "movie", "report": "report"}
    for name, cmd in commands.items():  # written, and known as ours by their content
        assert main(cmd) == 0, (name, capsys.readouterr().err)
        assert identify(outs[name])[0] == kinds[name], name
        assert main(cmd) == 0, name  # ours: replaced without --force
    capsys.readouterr()
    for name, cmd in commands.items():  # a file of the user's, or of another kind: kept
        for victim in (user, outs["report" if name != "report" else "figure"]):
            shutil.copy(victim, outs[name])
            before = outs[name].read_bytes()
            assert main(cmd) == 1, name
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and "--force to replace it" in err[0], (name, err)
            assert outs[name].read_bytes() == before, name
        assert main([*cmd, "--force"]) == 0, name
        assert identify(outs[name])[0] == kinds[name], name
    xr.open_dataset(archive).close()  # the archive itself untouched and readable
