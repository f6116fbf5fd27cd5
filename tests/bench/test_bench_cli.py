"""``repose bench``'s registry is lazy: a benchmark module is imported only when its command is
parsed, so ``repose --help``, ``repose run`` and ``repose bench --help`` import none of them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from bench.cli import COMMANDS

REPO = Path(__file__).resolve().parents[2]
TINY = REPO / "tests" / "workflows" / "data" / "tiny.toml"

# run in a fresh interpreter (this one has imported benchmarks already); prints the benchmark
# modules imported, after what the code printed
_PROBE = ("import sys\nfrom workflows.cli import build_parser, main\n{code}\n"
          "print(sorted(m for m in sys.modules if m == 'bench' or m.startswith('bench.')))\n")


def _bench_modules(code: str) -> tuple[list[str], str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-c", _PROBE.format(code=code)], cwd=REPO, env=env,
                       capture_output=True, text=True, check=True)
    *out, last = r.stdout.rstrip("\n").split("\n")
    return eval(last), "\n".join(out)  # a list literal of module names


def test_build_parser_and_help_import_no_benchmark():
    mods, _ = _bench_modules("build_parser()")
    assert mods == ["bench", "bench.cli"]
    mods, out = _bench_modules("try:\n    main(['bench', '--help'])\nexcept SystemExit:\n"
                               "    pass")
    assert mods == ["bench", "bench.cli"]
    for name, text in COMMANDS.items():  # every command listed, with its help line
        assert name in out and " ".join(text.split()[:4]) in " ".join(out.split())


def test_run_imports_no_benchmark(tmp_path):
    mods, out = _bench_modules(f"print('rc', main(['run', {str(TINY)!r}, '-o', "
                               f"{str(tmp_path / 'a.nc')!r}, '--dry-run']))")
    assert "rc 0" in out and "nothing was run" in out
    assert mods == ["bench", "bench.cli"]


def test_a_command_imports_its_own_module():
    mods, out = _bench_modules("a = build_parser().parse_args(['bench', 'failure', '--seeds', "
                               "'1'])\nprint(a.func.__module__, a.seeds)")
    assert out == "bench.failure 1"
    assert "bench.failure" in mods and not {f"bench.{n}" for n in COMMANDS} - {
        "bench.failure"} & set(mods)


def test_every_benchmark_module_is_registered_with_one_help():
    import importlib

    import bench

    modules = {p.stem for p in Path(bench.__file__).parent.glob("*.py")}
    assert modules - {"__init__", "cli", "common"} == set(COMMANDS)
    for name, text in COMMANDS.items():
        mod = importlib.import_module(f"bench.{name}")
        assert callable(mod.add_arguments) and callable(mod.run)
        assert not hasattr(mod, "HELP"), f"bench.{name}.HELP: its help is in bench.cli.COMMANDS"
        assert text and "\n" not in text
