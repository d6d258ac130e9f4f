"""Click's usage errors (a bad option value, an unknown option or command) as one line naming
the option, the value given and what is allowed, with a 'did you mean' for near misses."""

from __future__ import annotations

import signal
import sys

import typer

from plant.configuration import did_you_mean
from study.cli.common import EXIT_BAD_INPUT

try:  # typer >= 0.2x carries its own copy of click; older versions use click itself
    from typer import _click as click_api
except ImportError:  # pragma: no cover - depends on the installed typer
    import click as click_api


def given_value(args, param) -> str | None:
    """What the command line gave option ``param`` (the last of ``--opt V`` or ``--opt=V``)."""
    opts = set(getattr(param, "opts", ()) or ()) | set(getattr(param, "secondary_opts", ()) or ())
    value = None
    for i, arg in enumerate(args):
        name, eq, rest = arg.partition("=")
        if name in opts:
            value = rest if eq else (args[i + 1] if i + 1 < len(args) else None)
    return value


#: click's and typer's wordings of a bad value, and ours (one phrase each).
VALUE_PHRASES = (
    (r"^input should be a valid number.*|^'.*' is not a valid float\.?$", "not a number"),
    (r"^input should be a valid integer.*|^'.*' is not a valid integer\.?$", "not an integer"),
    (r"^input should be greater than or equal to (\S+?)\.?$", r"expected at least \1"),
    (r"^input should be less than or equal to (\S+?)\.?$", r"expected at most \1"),
    (r"^input should be greater than (\S+?)\.?$", r"expected more than \1"),
    (r"^input should be less than (\S+?)\.?$", r"expected less than \1"),
)


def one_line_usage_error(exc, args) -> str:
    """A click usage error as one line: the option, the value given and what is allowed."""
    import re
    message = " ".join(exc.format_message().split()).replace("Value error, ", "")
    ctx = getattr(exc, "ctx", None)
    see = f" (see '{ctx.command_path if ctx is not None else 'acstudy'} --help')"
    if hasattr(exc, "option_name") and hasattr(exc, "possibilities"):  # click's NoSuchOption
        close = sorted(exc.possibilities or ())
        return f"no such option {exc.option_name}" + (f"; did you mean {close[0]}?" if close else see)
    command = re.match(r"No such command '([^']*)'", message)
    if command and ctx is not None:
        known = ctx.command.list_commands(ctx)
        return f"no such command {command.group(1)!r}; expected one of {', '.join(known)}" + \
            did_you_mean(command.group(1), known)
    param = getattr(exc, "param", None)
    if param is None:
        return message[0].lower() + message[1:].rstrip(".") + see
    name = (getattr(param, "opts", None) or [param.name])[0]
    if type(exc).__name__ == "MissingParameter":
        return f"missing option {name}{see}"
    value = given_value(args, param)
    choices = re.search(r"is not one of (.*?)\.?$", message)
    if choices:
        allowed = re.findall(r"'([^']*)'", choices.group(1))
        return f"{name} {value!r}: expected one of {', '.join(allowed)}{did_you_mean(value, allowed)}"
    reason = re.sub(r"^Invalid value for '[^']*': ", "", message)
    reason = reason[0].lower() + reason[1:] if reason else "invalid"
    for pattern, phrase in VALUE_PHRASES:
        reason = re.sub(pattern, phrase, reason)
    return f"{name} {value!r}: {reason}" if value is not None else f"{name}: {reason}"


def _no_startup_check() -> bool:
    return False


#: Ends the console entry point's start-up and says whether Ctrl-C came during it
#: (:func:`study.console.started`, registered by :func:`on_startup_end`).
_startup_was_interrupted = _no_startup_check


def on_startup_end(check) -> None:
    """Register ``check()``, called when a command is about to run: it ends the start-up and
    returns True if Ctrl-C came while the command line loaded."""
    global _startup_was_interrupted
    _startup_was_interrupted = check


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt is in ``exc``'s chain of causes and contexts."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


class OneLineErrors(typer.core.TyperGroup):
    """The command group with click's usage errors (bad option values, unknown options) printed
    as one line 'error: ...' naming the option, the value and what is allowed, exit 2, instead of
    a usage block (and, with Rich, a box)."""

    def invoke(self, ctx):
        # An interrupt that a command does not handle itself (e.g. while run still imports its
        # pipeline, or during a simulate) ends like one it handles: one line, status 130, where
        # typer would exit silently. Every output is written atomically, so none is half-written.
        if _startup_was_interrupted():
            typer.echo("error: interrupted while acstudy was starting; nothing was run or written", err=True)
            raise typer.Exit(128 + signal.SIGINT)
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:
            typer.echo("error: interrupted; no output was left half-written", err=True)
            raise typer.Exit(128 + signal.SIGINT) from None
        except ImportError as exc:
            # Ctrl-C inside a compiled extension's initialisation (a command's lazy import of
            # pyarrow, scipy, ...) surfaces as "ImportError: initialization failed" caused by
            # the KeyboardInterrupt: the same interrupt.
            if not _caused_by_interrupt(exc):
                raise
            typer.echo("error: interrupted; no output was left half-written", err=True)
            raise typer.Exit(128 + signal.SIGINT) from None

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        args = list(sys.argv[1:] if args is None else args)
        try:
            result = super().main(args=args, prog_name="acstudy", complete_var=complete_var,
                                  standalone_mode=False, **extra)
        except click_api.exceptions.UsageError as exc:
            if type(exc).__name__ == "NoArgsIsHelpError" or exc.ctx is not None and not args:
                exc.show()  # no arguments at all: the help, as no_args_is_help asks
                code = exc.exit_code
            else:
                typer.echo(f"error: {one_line_usage_error(exc, args)}", err=True)
                code = EXIT_BAD_INPUT
            if not standalone_mode:
                raise
            sys.exit(code)
        except typer.Abort:
            if not standalone_mode:
                raise
            typer.echo("aborted", err=True)
            sys.exit(1)
        if standalone_mode:
            sys.exit(result if isinstance(result, int) else 0)
        return result


