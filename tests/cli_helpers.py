"""What the command-line tests share: a runner, the one-line refusal check, a study invocation
and a byte-for-byte snapshot of a folder."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from study.cli import app

runner = CliRunner()


def refused(args: list, *fragments: str) -> str:
    """Run the CLI; assert exit 2, one 'error:' line on stderr holding ``fragments``, no traceback."""
    result = runner.invoke(app, [str(a) for a in args])
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert not isinstance(result.exception, Exception) or isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def invoke(command: str, cfg: Path, out: Path, *extra: str):
    return runner.invoke(app, [command, "--config", str(cfg), "--out", str(out), *extra])


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
