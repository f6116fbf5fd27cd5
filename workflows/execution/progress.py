"""Progress of a run: cases done of total, failures, rate and time left (tqdm).

Contract: ``Progress(total, stream)`` counts finished cases (``update(record, label)``) and
prints messages (``message(text)``) on ``stream`` (None: silent). On a terminal a tqdm bar is
redrawn in place and messages are printed above it (``tqdm.write``); in a log (not a terminal)
tqdm's bar would be carriage-return noise, so a plain line with the same figures (tqdm's
``format_meter``: rate, elapsed and time left) is printed at most every ``every`` seconds and
at the end. A case that is not ok is printed at once, with its reason, either way. With
``notebook=True`` (``workflows.run`` from Python) the bar is tqdm.auto's, drawn whatever the
stream: a widget in Jupyter (ipywidgets), else tqdm's text bar; a kernel's stderr is no
terminal, yet a notebook redraws a bar in place.
"""

from __future__ import annotations

import math
import time
from typing import IO, Any

from tqdm import tqdm

from .records import Record

BAR = "{l_bar}{bar}| {n_fmt}/{total_fmt} cases [{elapsed}<{remaining}, {rate_fmt}]{postfix}"
LINE = "[{n_fmt}/{total_fmt}] cases done [{elapsed}<{remaining}, {rate_fmt}]{postfix}"


def _bar_class(notebook: bool) -> Any:
    """tqdm's bar, or tqdm.auto's for a notebook (its fallback to the text bar, where
    ipywidgets is missing, warned about once: said here by the docstring instead)."""
    if not notebook:
        return tqdm
    import warnings

    from tqdm import TqdmWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TqdmWarning)
        from tqdm.auto import tqdm as auto

    return auto


class Progress:
    """Cases done/total, failures, rate and time left on a stream (module docstring)."""

    def __init__(self, total: int, stream: IO[str] | None, every: float = 2.0,
                 notebook: bool = False) -> None:
        self.total = total
        self.stream = stream
        self.every = every
        self.done = 0
        self.counts = {"ok": 0, "failed": 0, "unstable": 0}
        self.t0 = time.monotonic()
        self._last = -math.inf
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.bar: Any = None
        if (self.tty or notebook) and stream is not None and total > 0:
            self.bar = _bar_class(notebook)(total=total, file=stream, bar_format=BAR,
                                            unit="case", dynamic_ncols=True, mininterval=0.5,
                                            leave=True)
            self.bar.set_postfix_str(self._postfix(), refresh=False)

    def _postfix(self) -> str:
        return f"{self.counts['failed']} failed, {self.counts['unstable']} unstable"

    def line(self) -> str:
        """The plain progress line of a log: done/total, elapsed<left, rate, failures."""
        return tqdm.format_meter(self.done, self.total, time.monotonic() - self.t0,
                                 unit="case", bar_format=LINE, postfix=self._postfix())

    def message(self, text: str) -> None:
        """A line of text (above the bar on a terminal)."""
        if self.stream is None:
            return
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def update(self, rec: Record, label: str = "") -> None:
        """Count one finished case; print it when it is not ok."""
        self.done += 1
        self.counts[rec.status] = self.counts.get(rec.status, 0) + 1
        if self.stream is None:
            return
        if rec.status != "ok":
            self.message(f"{rec.status}: {label or rec.id}: {rec.reason}")
        if self.bar is not None:
            self.bar.set_postfix_str(self._postfix(), refresh=False)
            self.bar.update(1)
            if self.done >= self.total:
                self.close()
            return
        now = time.monotonic()
        if now - self._last >= self.every or self.done == self.total:
            self._last = now
            self.stream.write(self.line() + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the bar (a run stopped early leaves it where it got to)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
