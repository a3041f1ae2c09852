"""The progress display of every long command: a bar on stderr, drawn only when stderr is a terminal.

The commands import this module inside their function (it loads rich.progress: start-up time).

:func:`progress_bar` gives a command a :class:`Bar`; the command passes :attr:`Bar.progress` (or, for
`dwl reproduce`, :meth:`Bar.phase`) to its library call, which reports through plain callbacks
(:mod:`dwl_cli.core.progress`) and never sees rich.  Rules:

* Nothing is drawn when stderr is not a terminal (a pipe, a file, typer's CliRunner) or with ``--quiet``;
  the callbacks are then None, so the work does not even report.
* Data go to stdout, the bar to stderr.  A command that prints data while the bar runs (`dwl practice`'s
  lines) prints them inside :meth:`Bar.paused`: the bar is wiped first and drawn again below them, so a line
  on a terminal is never cut by the bar.
* When the work ends, the bar's last state stays on stderr (one line: the label, the full bar, the count
  and the time it took); after an error or Ctrl-C it is wiped, and the error's one line is all that shows.
* `dwl reproduce`'s phases: each phase's message is a log line (also without a terminal, as
  ``dwl reproduce: <message>``, unless ``--quiet``), with the phase's bar below it while it runs.
"""

from __future__ import annotations

import sys
from contextlib import contextmanager
from datetime import timedelta
from typing import Any, Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, ProgressColumn, Task, TextColumn, TimeElapsedColumn
from rich.table import Column
from rich.text import Text

from dwl_cli.core.progress import Progress as Report  # a progress callback; rich's Progress is the display


class Bar:
    """One command's progress display (see the module docstring); made by :func:`progress_bar`."""

    def __init__(self, console: Console, live: Any, log: str | None):
        self._console = console
        self._live = live  # a rich Progress, or None when nothing is drawn
        self._log = log
        self._task: Any = None
        self.progress: Report | None = None
        """The progress callback of the current phase (None when nothing is drawn)."""

    def phase(self, label: str, unit: str | None = None) -> Report | None:
        """Start a phase of the work (the previous one ends); returns its progress callback, or None when
        nothing is drawn.  With ``unit`` the bar counts "done/total unit", else it shows a percentage."""
        if self._log is not None:
            self._console.print(Text.assemble((f"{self._log}:", "dim"), " ", label), soft_wrap=True)
        if self._live is None:
            return None
        if self._task is not None:
            self._live.remove_task(self._task)
        self._task = self._live.add_task("" if self._log is not None else label, total=None, unit=unit or "")
        task, live = self._task, self._live

        def report(done: float, of: float) -> None:
            live.update(task, completed=done, total=of)

        self.progress = report
        return report

    @contextmanager
    def paused(self) -> Iterator[None]:
        """Output to stdout inside this block lands above the bar, never inside its line."""
        if self._live is None:
            yield
            return
        self._live.stop()  # wipes the bar (transient) and hands the terminal's cursor back
        try:
            yield
        finally:
            self._live.start()

    def _last(self) -> Any:
        """The current phase's row, finished, for the log; None for reproduce's phases (their message is the log)."""
        if self._live is None or self._task is None or self._log is not None:
            return None
        task = next(t for t in self._live.tasks if t.id == self._task)
        self._live.update(self._task, total=task.total or 1, completed=task.total or 1)
        return self._live.make_tasks_table([task])


def _on_terminal(console: Console) -> bool:
    """Whether stderr is a terminal: the stream says so (not only rich, which FORCE_COLOR can persuade)."""
    isatty = getattr(sys.stderr, "isatty", None)
    try:
        return bool(isatty and isatty()) and console.is_terminal and not console.is_dumb_terminal
    except ValueError:  # a closed stream
        return False


@contextmanager
def progress_bar(label: str | None, quiet: bool, unit: str | None = None, log: str | None = None) -> Iterator[Bar]:
    """A :class:`Bar` on stderr for the block, with a first phase ``label`` (counted in ``unit`` if given) unless
    ``label`` is None; ``log`` (`dwl reproduce`): each phase's message is a log line prefixed ``log:``."""
    console = Console(stderr=True)
    if quiet or not _on_terminal(console):
        bar = Bar(console, None, None if quiet else log)
        if label is not None:
            bar.phase(label, unit)
        yield bar
        return
    whole = Column(no_wrap=True)  # at a narrow terminal only the bar shrinks: a label, count or time is never cut
    columns = [TextColumn("{task.description}", table_column=whole), BarColumn(), _Count(table_column=whole),
               TimeElapsedColumn(table_column=whole), _Left(table_column=whole)]
    live = Progress(*columns, console=console, transient=True, redirect_stdout=False, redirect_stderr=False)
    bar = Bar(console, live, log)
    with live:
        if label is not None:
            bar.phase(label, unit)
        yield bar
        last = bar._last()
    if last is not None:
        console.print(last)


class _Count(ProgressColumn):
    """The count column: "3/23 runs" for a phase with a unit, "45%" for one without; blank before the first report."""

    def render(self, task: Task) -> Text:
        if task.total is None:
            return Text("")
        if task.fields.get("unit"):
            return Text(f"{int(task.completed)}/{int(task.total)} {task.fields['unit']}", style="progress.download")
        return Text(f"{task.percentage:>3.0f}%", style="progress.percentage")


class _Left(ProgressColumn):
    """The time left while a phase runs ("~0:00:12 left"); blank when it is finished or not yet known."""

    max_refresh = 0.5

    def render(self, task: Task) -> Text:
        left = task.time_remaining
        if task.finished or left is None:
            return Text("")
        return Text(f"~{timedelta(seconds=int(left))} left", style="progress.remaining")
