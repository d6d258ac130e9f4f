"""The README's and the docs pages' runnable examples run as written, so the documentation cannot rot."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"


def pages() -> list[Path]:
    """The README and every page under docs/."""
    return [README, *sorted((REPO / "docs").glob("*.md"))]


def python_block(section: str) -> tuple[Path, str]:
    """The page holding the heading ``section`` (any level) and the first ```python block under it."""
    for page in pages():
        text = page.read_text(encoding="utf-8")
        heading = re.search(rf"^#+ {re.escape(section)}\n", text, re.M)
        if heading:
            found = re.search(r"```python\n(.*?)```", text[heading.end():], re.S)
            assert found, f"{page.name} section {section!r} has no python block"
            return page, found.group(1)
    raise AssertionError(f"no page has a section {section!r}")


def test_plug_in_your_own_controller_example_runs(capsys):
    page, code = python_block("Plug in your own controller")
    exec(compile(code, f"{page}: Plug in your own controller", "exec"), {"__name__": "__main__"})
    printed = capsys.readouterr().out
    assert re.fullmatch(r"RMSE \d+\.\d\d °C, W_T \d+\.\d kJ, fan \d+\.\d kJ\n", printed), printed


def test_ci_runs_exactly_the_readme_test_command():
    readme = README.read_text(encoding="utf-8")
    setup = readme.split("## Set up", 1)[1].split("\n## ", 1)[0]
    commands = [line.strip() for line in setup.splitlines() if line.startswith("    python3 -m pip")]
    assert len(commands) == 2, commands
    ci_lines = [line for line in (REPO / ".ci" / "run").read_text().splitlines() if line.startswith("python3")]
    assert ci_lines == [commands[1]]
