"""The ``acstudy`` console entry point, free of heavy imports.

Loading the command line (numpy, numba, typer, the plant) takes about a second. An interrupt
(Ctrl-C) during it is only recorded; once the command line is loaded, :func:`started` reports
it and the command ends in one line and status 130, as an interrupt of a running command does,
instead of a traceback from whichever import it hit. (An interrupt in the interpreter's own
start-up, the ~0.1 s before this module runs, is Python's to report.)
"""

from __future__ import annotations

import signal

_interrupted: list[int] = []
_previous_handler = None


def _record(signum, frame) -> None:
    _interrupted.append(signum)


def started() -> bool:
    """The end of start-up: Python's own Ctrl-C handling back in place; True if Ctrl-C came
    while the command line loaded (always False when acstudy was not started here)."""
    global _previous_handler
    if _previous_handler is not None:
        signal.signal(signal.SIGINT, _previous_handler)
        _previous_handler = None
    return bool(_interrupted)


def main() -> None:
    global _previous_handler
    _previous_handler = signal.signal(signal.SIGINT, _record)
    from study.cli import main as command_line
    from study.cli.errors import on_startup_end
    on_startup_end(started)
    command_line()
