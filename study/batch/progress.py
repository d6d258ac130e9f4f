"""The progress of a study's tasks on stderr: counts, failures and an ETA (:class:`Progress`)."""

from __future__ import annotations

import math
import statistics
import time
from collections import Counter
from typing import Hashable, Iterable


class Progress:
    """Completed / failed counts and an ETA on stderr: a ``rich.progress`` bar on a terminal, a
    line every 5 s otherwise (logs, CI).

    The rate is measured from the first finished task on, so worker start-up (imports, property
    tables) does not inflate the first ETA; it is shown once ``MIN_TASKS_FOR_ETA`` more finished.
    Where the kinds of the tasks to run are known (:meth:`expect`: family and cycle, whose runs
    differ up to twentyfold in cost), each remaining task counts at the median time of its kind's
    finished ones (:meth:`price_s`; a resume's earlier ones too, :meth:`seed`), divided among the
    local workers (or scaled by the throughput so far on a cluster), and the ETA waits ("--")
    until every kind still to run, or its group, has three times: the rate
    of the tasks so far alone was optimistic while peers finished and a worker still compiled
    the controller (a first study on a new machine: "ETA 17 s" with a minute to go), and the
    throughput since the first task pessimistic after that compile (328 s with 89 s to go).
    """

    MIN_TASKS_FOR_ETA = 3
    #: Times a kind needs before its median prices it (else its group's): a first task that
    #: compiled the kernels (~30 s) must not set a kind's price alone.
    MIN_TIMES_PER_KIND = 3

    def __init__(self, total: int, already: int, stream, clock=time.perf_counter):
        self.total, self.done, self.failed = total, already, 0
        self.stream = stream
        self.clock = clock
        self.start = clock()
        self.first_done_at = None
        self.started_with = already
        self.last_print = 0.0
        self.bar = None
        self.pending: Counter[Hashable] = Counter()   # tasks to run per kind, where :meth:`expect` named them
        self.seconds: dict[Hashable, list[float]] = {}   # finished tasks' own times per kind
        self.group_seconds: dict[Hashable, list[float]] = {}   # the same per group (:func:`_group`)
        self.after_first: Counter[Hashable] = Counter()   # tasks finished after the first, per kind
        self.workers: int | None = None
        self._medians: dict = {}   # median times per kind and group, until the next time of theirs
        if hasattr(stream, "isatty") and stream.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn
            self.bar = Bar(BarColumn(bar_width=16), MofNCompleteColumn(), TextColumn("{task.fields[status]}"),
                           console=Console(file=stream), transient=False)
            self.bar_task = self.bar.add_task("tasks", total=total, completed=already, status="")
            self.bar.start()

    def expect(self, kinds: Iterable[Hashable], workers: int | None = None) -> None:
        """The kinds of tasks about to run (one entry per task), for the ETA, and how many local
        workers run them (None: unknown, a cluster's; the ETA then scales by the throughput)."""
        self.pending.update(kinds)
        self.workers = workers

    def update(self, ok: bool, kind: Hashable | None = None, seconds: float | None = None) -> None:
        """One task finished: ``kind`` and its own time ``seconds`` (where :meth:`expect` named kinds)."""
        self.done += 1
        self.failed += 0 if ok else 1
        now = self.clock()
        if kind is not None and self.pending[kind] > 0:
            self.pending[kind] -= 1
            if seconds is not None and math.isfinite(seconds):   # a crashed worker's row has none
                self.seed(kind, seconds)
                if self.first_done_at is not None:
                    self.after_first[kind] += 1
        if self.first_done_at is None:
            self.first_done_at = now
        if self.bar is not None:
            self.bar.update(self.bar_task, completed=self.done, status=self.status(now))
        elif now - self.last_print > 5.0 or self.done == self.total:
            self.last_print = now
            self.stream.write(self.line(now) + "\n")
            self.stream.flush()

    def add(self, count: int, done: int = 0) -> None:
        """``count`` more tasks (held-out scoring), ``done`` of them already finished (a search's
        replayed trials)."""
        self.total += count
        self.done += done
        self.started_with += done
        if self.bar is not None:
            self.bar.update(self.bar_task, total=self.total, completed=self.done)

    def note(self, text: str) -> None:
        """One line of news (e.g. a cluster without workers) beside the progress."""
        if self.bar is not None:
            self.bar.console.print(text, markup=False, highlight=False)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def seed(self, kind: Hashable, seconds: float) -> None:
        """A task of ``kind`` finished in an earlier run (a resume): its time prices the kind."""
        if math.isfinite(seconds):
            self.seconds.setdefault(kind, []).append(seconds)
            self.group_seconds.setdefault(_group(kind), []).append(seconds)
            self._medians.pop(kind, None)
            self._medians.pop(("group", _group(kind)), None)

    def _median(self, key, times: list[float]) -> float:
        if key not in self._medians:
            self._medians[key] = statistics.median(times)
        return self._medians[key]

    def price_s(self, kind: Hashable) -> float | None:
        """A task's expected time: its kind's median with :data:`MIN_TIMES_PER_KIND` times, else
        its group's (SLMPC or rule-based, the kind's first entry), else None (not known yet)."""
        own = self.seconds.get(kind, [])
        if len(own) >= self.MIN_TIMES_PER_KIND:
            return self._median(kind, own)
        group = self.group_seconds.get(_group(kind), [])
        if len(group) >= self.MIN_TIMES_PER_KIND:
            return self._median(("group", _group(kind)), group)
        return None

    def eta_s(self, now: float) -> float:
        """Seconds to go at the rate since the first finished task (inf until it is known), each
        task weighted by its kind's median time where kinds are known (:meth:`price_s`)."""
        since_first = self.done - self.started_with - 1
        if self.first_done_at is None or since_first < self.MIN_TASKS_FOR_ETA or now <= self.first_done_at:
            return math.inf
        remaining = {kind: n for kind, n in self.pending.items() if n > 0}
        if not remaining:
            return (self.total - self.done) * (now - self.first_done_at) / since_first
        prices = {kind: self.price_s(kind) for kind in {*remaining, *self.after_first}}
        if any(prices[kind] is None for kind in remaining):
            return math.inf   # a kind still to run has no time yet, nor has its group
        done = sum(n * prices[kind] for kind, n in self.after_first.items() if prices[kind] is not None)
        counted = sum(n for kind, n in self.after_first.items() if prices[kind] is not None)
        if done <= 0.0 or counted == 0:
            return math.inf
        # Tasks not yet expected (an adaptive search's later generations) count as the average
        # finished one.
        unexpected = max(0, self.total - self.done - sum(remaining.values()))
        to_go = sum(n * prices[kind] for kind, n in remaining.items()) + unexpected * done / counted
        if self.workers:   # local workers, each running its tasks one after another
            return to_go / min(self.workers, sum(remaining.values()) + unexpected)
        return to_go * (now - self.first_done_at) / done   # at the throughput measured so far

    def status(self, now: float) -> str:
        rate = (self.done - self.started_with) / max(now - self.start, 1e-9)
        eta = self.eta_s(now)
        eta_text = f"{eta:5.0f} s" if math.isfinite(eta) else "   -- "
        kept = f"{self.started_with} done before, " if self.started_with else ""   # a resume
        return f"{self.failed} failed, {kept}{rate:4.1f} tasks/s, ETA {eta_text}"

    def line(self, now: float) -> str:
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        return f"[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} done, {self.status(now)}"

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _group(kind: Hashable) -> Hashable:
    """A kind's group: the first entry of a (group, name) kind, else the kind itself."""
    return kind[0] if isinstance(kind, tuple) else kind
