"""The progress of a run (tqdm): a bar on a terminal, plain lines in a log."""

from __future__ import annotations

import io

from workflows.execution.progress import Progress
from workflows.execution.records import Record


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_log_gets_plain_lines_with_the_failures_at_once():
    log = io.StringIO()
    p = Progress(3, log, every=3600.0)  # one line per hour at most: only the first and last
    p.message("study s: 3 cases")
    p.update(Record("a", "case", "ok"), "aspect = 1")
    p.update(Record("b", "case", "failed", reason="ValueError: boom"), "aspect = 2")
    p.update(Record("c", "case", "unstable", reason="overlap"), "aspect = 3")
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines[0] == "study s: 3 cases"
    assert lines[1].startswith("[1/3] cases done [")
    assert lines[2] == "failed: aspect = 2: ValueError: boom"
    assert lines[3] == "unstable: aspect = 3: overlap"
    assert lines[4].startswith("[3/3] cases done [") and lines[4].endswith(
        ", 1 failed, 1 unstable")
    assert len(lines) == 5  # the second case printed no line (within `every`)


def test_a_terminal_gets_a_bar_with_messages_above_it():
    tty = Terminal()
    p = Progress(2, tty)
    p.message("numba cache warm (1.0 s)")
    p.update(Record("a", "case", "failed", reason="boom"), "seed = 0")
    p.update(Record("b", "case", "ok"), "seed = 1")
    out = tty.getvalue()
    assert "\rnumba cache warm (1.0 s)\n" in out
    assert "\rfailed: seed = 0: boom\n" in out
    last = out.rstrip("\n").split("\r")[-1]
    assert "2/2 cases" in last and last.endswith("1 failed, 0 unstable")
    assert out.endswith("\n") and p.bar is None  # closed at the last case


def test_silent_without_a_stream():
    p = Progress(1, None)
    p.message("nothing")
    p.update(Record("a", "case", "failed", reason="x"))
    assert p.done == 1 and p.counts["failed"] == 1
