"""The README's runnable examples run as written, so the documentation cannot rot."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_block(section: str) -> str:
    """The first ```python block under the README heading ``section``."""
    text = README.read_text(encoding="utf-8")
    start = text.index(f"## {section}\n")
    found = re.search(r"```python\n(.*?)```", text[start:], re.S)
    assert found, f"README section {section!r} has no python block"
    return found.group(1)


def test_plug_in_your_own_controller_example_runs(capsys):
    code = readme_block("Plug in your own controller")
    exec(compile(code, f"{README}: Plug in your own controller", "exec"), {"__name__": "__main__"})
    printed = capsys.readouterr().out
    assert re.fullmatch(r"RMSE \d+\.\d\d °C, W_T \d+\.\d kJ, fan \d+\.\d kJ\n", printed), printed


def test_ci_runs_exactly_the_readme_test_command():
    readme = README.read_text(encoding="utf-8")
    setup = readme.split("## Set up", 1)[1].split("\n## ", 1)[0]
    commands = [line.strip() for line in setup.splitlines() if line.startswith("    python3 -m pip")]
    assert len(commands) == 2, commands
    ci_lines = [line for line in (README.parent / ".ci" / "run").read_text().splitlines() if line.startswith("python3")]
    assert ci_lines == [commands[1]]
