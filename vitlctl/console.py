"""The command line's consoles, its one way to fail (a one-line error on stderr, exit code 2) and the progress
of long commands (``ProgressLog``, ``FlightProgress``; ``real_time_factor`` formats the factor everywhere).

Every command group (``vitlctl/cli/``, ``render/cli.py``, ``perception/cli.py``,
``gui/cli.py``) and the flight's Hydra entry point (``fly.py``) use these.
"""

from __future__ import annotations

import math
import time

import typer
from rich.console import Console
from rich.markup import escape

# Tables are wide: give them room even when stdout is not a terminal (CI logs, pipes).
console = Console(width=max(Console().width, 120))
err_console = Console(stderr=True)

# typer context settings of commands whose extra arguments are Hydra overrides
PASS_THROUGH = {"allow_extra_args": True, "ignore_unknown_options": True}


def error(message: str) -> None:
    """Print ``error: <message>`` on stderr, as one line."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)


def fail(message: str, code: int = 2):
    """A command's bad input: the one-line error, then exit with ``code``."""
    error(message)
    raise typer.Exit(code)


# events worth a console line while a flight runs: the failsafes' transitions and the processes' fates
NOTEWORTHY = ("failsafe_", "backup_source", "process_lost", "restart", "fault_injected", "fault_cleared", "recording_failed",
              "filter_reset", "waiting_for_fix", "armed")


def noteworthy(kind: str) -> bool:
    return kind.startswith(NOTEWORTHY)


class EventLines:
    """A tap that prints each noteworthy event as one line, as it happens (``t = ... s  kind: detail``)."""

    def __init__(self, out: Console | None = None):
        self.out = out or console

    def __call__(self, topic: str, msg, t: float) -> None:
        if topic == "events" and noteworthy(msg.kind):
            self.out.print(f"t = {msg.t:7.2f} s  {msg.kind}: {msg.detail}", highlight=False, soft_wrap=True)


# ---- progress -------------------------------------------------------------------------------------------------------
#
# A long command shows its progress live on a terminal (a rich bar, redrawn at most REDRAW_S apart) and, where its
# output is not a terminal (a log file, a pipe, CI), prints one plain line at most every LOG_EVERY_S of wall time
# instead: a log gets no cursor codes and no final bar, and is never silent for minutes.

LOG_EVERY_S = 10.0  # a log's progress line period [s of wall time]
REDRAW_S = 0.25  # a terminal's progress display: at most 4 redraws a second [s of wall time]


def real_time_factor(x: float) -> str:
    """Simulated seconds per wall second as printed everywhere: two significant figures below 10, whole numbers
    from 10 up (``0.3572 -> "0.36x"``, ``2.26 -> "2.3x"``, ``19.3 -> "19x"``); ``"-"`` when not finite."""
    if not math.isfinite(x):
        return "-"
    if x >= 9.95:
        return f"{x:.0f}x"
    if x >= 0.995:
        return f"{x:.1f}x"
    if x <= 0.0:
        return "0x"
    x = float(f"{x:.2g}")  # two significant figures (0.0996 -> 0.1), shown with at least 2 and at most 4 decimals
    decimals = min(4, max(2, 1 - math.floor(math.log10(x))))
    return f"{x:.{decimals}f}x"


def flight_line(t_s: float, end_s: float, phase: str, fixes: int | None, rtf: float) -> str:
    """A simulated flight's progress in one line: ``t = 40.0/102.0 s  leg1  fixes 180  1.8x real time``
    (``fixes``: those the filter applied; ``None`` where the estimator keeps no count; either left out when
    unknown)."""
    parts = [f"t = {t_s:.1f}/{end_s:.1f} s", phase]
    if fixes is not None:
        parts.append(f"fixes {fixes}")
    if math.isfinite(rtf) and rtf > 0:  # none yet on the first tick
        parts.append(f"{real_time_factor(rtf)} real time")
    return "  ".join(parts)


class Every:
    """True at most once every ``period_s`` of ``clock`` (the first time after one period; 0 or less: never)."""

    def __init__(self, period_s: float, clock=time.monotonic):
        self.period_s = float(period_s)
        self.clock = clock
        self.next = clock() + self.period_s if self.period_s > 0 else math.inf

    def __call__(self) -> bool:
        now = self.clock()
        if now < self.next:
            return False
        self.next = now + self.period_s
        return True


class ProgressLog:
    """A long command's progress: a rich bar on a terminal; in a log, ``title done/total: line`` (or ``title 45%:
    line`` for a fraction) at most every ``every_s`` of wall time, and every ``note`` line.

    ``total``: a count (``count=True``: ``3/20``) or 1.0 for a fraction of the work.  ``update(done, line)``
    is cheap between redraws, so a loop may call it on every iteration; ``note(done, line)`` reports a unit of
    work finished (a flight, a window): a log always gets it, the terminal shows it on the bar.
    """

    def __init__(self, title: str, total: float, out: Console | None = None, *, count: bool = True,
                 every_s: float = LOG_EVERY_S, live: bool | None = None, transient: bool = False, clock=time.monotonic):
        self.title, self.total, self.count = title, total, count
        self.out = out or console
        self.live = self.out.is_terminal if live is None else live
        self.transient = transient
        self.clock = clock
        self.log_due = Every(every_s, clock)
        self.redraw_due = Every(REDRAW_S, clock)
        self.bar = None
        self.task = None
        self.latest = None  # (done, line) of the last update

    def __enter__(self) -> ProgressLog:
        if self.live:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn
            from rich.table import Column

            self.bar = Progress(TextColumn(f"[bold]{escape(self.title)}", table_column=Column(no_wrap=True)),
                                BarColumn(bar_width=20),
                                MofNCompleteColumn() if self.count else TaskProgressColumn(), _time_column(),
                                _line_column(),
                                console=_live_console(self.out), auto_refresh=False, transient=self.transient)
            self.bar.start()
            self.task = self.bar.add_task("", total=self.total)
            self.bar.refresh()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            if self.latest is not None:  # the last update, drawn or not
                done, line = self.latest
                self.bar.update(self.task, completed=done, total=self.total, description=escape(line))
            self.bar.refresh()
            self.bar.stop()
            self.bar = None

    def done_text(self, done: float) -> str:
        return f"{done:g}/{self.total:g}" if self.count else f"{100.0 * done / self.total:.0f}%"

    def update(self, done: float, line: str = "", total: float | None = None) -> None:
        if total is not None:
            self.total = total
        if self.bar is not None:
            self.latest = (done, line)
            if self.redraw_due():
                self.bar.update(self.task, completed=done, total=self.total, description=escape(line))
                self.bar.refresh()
        elif self.log_due():
            self.out.print(f"{self.title} {self.done_text(done)}: {line}", highlight=False, markup=False,
                           soft_wrap=True)

    def note(self, done: float, line: str) -> None:
        if self.bar is not None:
            self.latest = (done, line)
            self.bar.update(self.task, completed=done, description=escape(line))
            self.bar.refresh()
        else:
            self.out.print(f"{self.title} {self.done_text(done)}: {line}", highlight=False, markup=False,
                           soft_wrap=True)


def _live_console(out: Console) -> Console:
    """The console a live display draws on: the terminal's own width (the shared ``console`` is 120 wide at least,
    for tables; a live line wider than the terminal would wrap and be drawn again below itself).  Lines printed
    meanwhile through any console on stdout go above the display (rich redirects stdout while it is live)."""
    return Console() if out is console else out


def clock_time(s: float) -> str:
    """Wall time as ``m:ss``, or ``h:mm:ss`` from an hour up."""
    s = int(max(0.0, s))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def _time_column():
    """``0:12 (~0:34 left)``: elapsed, and rich's estimate from the recent pace; never wrapped."""
    from rich.progress import ProgressColumn
    from rich.table import Column
    from rich.text import Text

    class TimeColumn(ProgressColumn):
        def render(self, task) -> Text:
            left = task.time_remaining
            return Text(clock_time(task.elapsed or 0.0) + (f" (~{clock_time(left)} left)" if left is not None else ""),
                        style="progress.elapsed")

    return TimeColumn(table_column=Column(no_wrap=True))


def _line_column():
    """The progress line: one line on the display, cut with an ellipsis on a narrow terminal."""
    from rich.progress import TextColumn
    from rich.table import Column

    return TextColumn("{task.description}", table_column=Column(no_wrap=True, overflow="ellipsis"))


class FlightProgress:
    """A simulated flight's progress (``flight_line``): live on a terminal, one log line every ``log_every_s``
    of wall time elsewhere (0: none), ``prefix`` before each (a sweep's job).

    The flight's loop calls it through its stop predicate (``watch``): one clock read a tick, and the flight's
    figures (``status()``: ``(end_s, phase, fixes)``) are read only when a redraw or a log line is due, so the
    200 Hz loop pays nothing measurable; a flight without it pays nothing at all.
    """

    def __init__(self, name: str, out: Console | None = None, *, live: bool | None = None,
                 log_every_s: float = LOG_EVERY_S, prefix: str = "", clock=time.monotonic):
        self.name = name
        self.out = out or console
        self.live = self.out.is_terminal if live is None else live
        self.prefix = prefix
        self.clock = clock
        self.period_s = REDRAW_S if self.live else float(log_every_s)
        self.lines = 0  # log lines printed
        self.bar = None
        self.task = None

    def __enter__(self) -> FlightProgress:
        if self.live:
            from rich.progress import BarColumn, Progress, TextColumn
            from rich.table import Column

            self.bar = Progress(TextColumn(f"[bold]{escape(self.prefix)}fly {escape(self.name)}",
                                           table_column=Column(no_wrap=True)), _line_column(),
                                BarColumn(bar_width=20), _time_column(),
                                console=_live_console(self.out), auto_refresh=False, transient=False)
            self.bar.start()
            self.task = self.bar.add_task("building the flight ...", total=None)
            self.bar.refresh()
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None

    def watch(self, stop, status):
        """``stop`` (the flight's stop predicate, ``t -> reason | None``) that also shows the progress; ``status()``
        gives ``(end_s, phase, fixes)`` of the flight now."""
        clock, period, log = self.clock, self.period_s, self.bar is None
        if period <= 0:  # no display and no log lines: the loop keeps its own predicate
            return stop
        wall0 = clock()
        due = wall0 + period if log else wall0  # a terminal draws the first tick; a log waits a period
        show = self._print if log else self._show

        def stop_showing_progress(t: float):
            nonlocal due
            now = clock()
            if now >= due:
                due = now + period
                show(t, status(), now - wall0)
            reason = stop(t)
            if reason and not log:  # the display ends where the flight stopped (a log has its closing line)
                show(t, status(), now - wall0)
            return reason

        return stop_showing_progress

    def _line(self, t: float, status, wall_s: float) -> str:
        end_s, phase, fixes = status
        return flight_line(t, max(end_s, t), phase, fixes, t / wall_s if wall_s > 0 else math.inf)

    def _show(self, t: float, status, wall_s: float) -> None:
        end_s = max(status[0], t)
        self.bar.update(self.task, completed=t, total=end_s, description=escape(self._line(t, status, wall_s)))
        self.bar.refresh()

    def _print(self, t: float, status, wall_s: float) -> None:
        self.lines += 1
        self.out.print(self.prefix + self._line(t, status, wall_s), highlight=False, markup=False, soft_wrap=True)
