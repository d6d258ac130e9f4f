"""The README and the docs pages state only what holds, so the documentation cannot rot: their
runnable examples run as written, the commands they state exist with the options they give, the
files they name are there, CI runs the README's test command, the README stays a short front page
and every link on every page reaches its page and heading."""

import re
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = REPO / "docs"
README_MAX_LINES = 250

#: What a runnable example prints, by the heading it stands under.
PRINTS = {"Plug in your own controller": r"T_ref \d+\.\d °C on SC03: RMSE \d+\.\d\d °C \(baseline \d+\.\d\d\), "
                                        r"W_T \d+\.\d kJ \(baseline \d+\.\d\)\n"}


def pages() -> list[Path]:
    """The README and every page under docs/."""
    return [README, *sorted(DOCS.glob("*.md"))]


def page_id(page: Path) -> str:
    return str(page.relative_to(REPO))


def fenced_blocks(text: str) -> list[tuple[str, str, int]]:
    """(language, content, offset) of every fenced block."""
    return [(m.group(1), m.group(2), m.start()) for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M)]


def without_fenced_blocks(text: str) -> str:
    return re.sub(r"^```\w*\n.*?^```", "", text, flags=re.S | re.M)


def heading_before(text: str, offset: int) -> str:
    found = re.findall(r"^#+ (.+)$", text[:offset], re.M)
    return found[-1] if found else ""


#: Fenced blocks that hold commands (a tree or a diagram is fenced as ``text``).
SHELL = ("", "sh", "bash", "shell", "console")


def code_texts(page: Path) -> list[str]:
    """Everything the page sets as code: shell blocks, indented lines, inline code spans."""
    text = page.read_text(encoding="utf-8")
    prose = without_fenced_blocks(text)
    return ([content for lang, content, _ in fenced_blocks(text) if lang in SHELL]
            + [line for line in prose.splitlines() if line.startswith("    ")]
            + re.findall(r"`([^`]+)`", prose))


def python_blocks() -> list[tuple[Path, str, str]]:
    """(page, heading above, code) of every ```python block on every page."""
    found = []
    for page in pages():
        text = page.read_text(encoding="utf-8")
        found += [(page, heading_before(text, at), code) for lang, code, at in fenced_blocks(text) if lang == "python"]
    return found


def test_the_controller_example_is_on_a_page():
    assert "Plug in your own controller" in [heading for _, heading, _ in python_blocks()]


@pytest.mark.parametrize("block", python_blocks(), ids=lambda block: f"{page_id(block[0])}: {block[1]}")
def test_every_python_block_on_every_page_runs(block, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # what a block writes lands here
    page, heading, code = block
    exec(compile(code, f"{page}: {heading}", "exec"), {"__name__": "__main__"})
    printed = capsys.readouterr().out
    if heading in PRINTS:
        assert re.fullmatch(PRINTS[heading], printed), printed


@pytest.mark.parametrize("page", pages(), ids=page_id)
def test_every_toml_block_parses(page):
    for lang, content, _ in fenced_blocks(page.read_text(encoding="utf-8")):
        if lang == "toml":
            tomllib.loads(content)


def cli_options() -> dict[str, set[str]]:
    """Every acstudy command and the options it takes."""
    import typer.main
    from study.cli import app
    group = typer.main.get_command(app)
    return {name: {"--help"} | {opt for param in command.params for opt in [*param.opts, *param.secondary_opts]}
            for name, command in group.commands.items()}


def stated_commands(page: Path) -> list[tuple[str, list[str], str]]:
    """(command, options, as written) of every ``acstudy COMMAND ...`` the page sets as code."""
    found = []
    for code in code_texts(page):
        for piece in code.split("&&"):
            match = re.search(r"(?:^|\s)acstudy\s+([a-z][a-z0-9-]*)(.*)", piece, re.S)
            if match:
                options = re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", match.group(2))
                found.append((match.group(1), options, " ".join(piece.split())))
    return found


@pytest.mark.parametrize("page", pages(), ids=page_id)
def test_every_command_a_page_states_exists_with_its_options(page):
    known = cli_options()
    wrong = []
    for command, options, written in stated_commands(page):
        if command not in known:
            wrong.append(f"{written}: no command {command!r}")
        else:
            wrong += [f"{written}: {command} takes no {option}" for option in options if option not in known[command]]
    assert wrong == []


def test_the_pages_state_commands():
    assert {page.name for page in pages() if stated_commands(page)} >= {"README.md", "results.md", "controllers.md", "speed.md"}


#: Where a path a page names may start: the repository's own folders.
REPO_FOLDERS = ("plant/", "mpc/", "study/", "configs/", "tests/", "benchmarks/", "docs/", ".ci/")


@pytest.mark.parametrize("page", pages(), ids=page_id)
def test_every_repository_path_a_page_names_exists(page):
    missing = []
    for code in code_texts(page):
        for token in re.findall(r"[\w./-]+", code):
            token = token.rstrip(".,")
            if token.startswith(REPO_FOLDERS) and not re.search(r"[<>*{}]", token) and not (REPO / token).exists():
                missing.append(token)
    assert missing == []


def test_ci_runs_exactly_the_readme_test_command():
    readme = README.read_text(encoding="utf-8")
    setup = readme.split("## Set up", 1)[1].split("\n## ", 1)[0]
    commands = [line.strip() for line in setup.splitlines() if line.startswith("    python3 -m pip")]
    assert len(commands) == 2, commands
    ci_lines = [line for line in (REPO / ".ci" / "run").read_text().splitlines() if line.startswith("python3")]
    assert ci_lines == [commands[1]]


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces as hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    for heading in re.findall(r"^#+ (.+)$", without_fenced_blocks(page.read_text(encoding="utf-8")), re.M):
        base = slug(heading)
        seen[base if base not in seen else f"{base}-{seen[base]}"] = 0
        seen[base] = seen.get(base, 0) + 1
    return set(seen)


def links(page: Path) -> list[str]:
    """Every link and image target of the page outside code, web addresses left out."""
    prose = re.sub(r"`[^`]+`", "", without_fenced_blocks(page.read_text(encoding="utf-8")))
    return [target for target in re.findall(r"\]\(([^)\s]+)\)", prose) if not re.match(r"[a-z]+:", target)]


def test_the_readme_is_a_short_front_page_linking_every_docs_page():
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines; move a topic to docs/"
    linked = {(README.parent / target.split("#")[0]).resolve() for target in links(README)}
    assert [page.name for page in sorted(DOCS.glob("*.md")) if page.resolve() not in linked] == []


def test_the_readme_keeps_the_architecture_tree_of_every_module():
    """Every entry of the tree exists, and every module of plant/, mpc/ and study/ (at any depth,
    package __init__ files aside unless listed) is in it; two spaces indent one folder level."""
    readme = README.read_text(encoding="utf-8")
    section = readme.split("\n## Architecture\n", 1)[1].split("\n## ", 1)[0]
    tree = fenced_blocks(section)[0][1]
    listed, folders = set(), []
    for line in tree.splitlines():
        depth = (len(line) - len(line.lstrip(" "))) // 2
        name = line.split()[0]
        folders = folders[:depth]
        path = "".join(folders) + name
        listed.add(path)
        if name.endswith("/"):
            folders.append(name)
    assert [name for name in sorted(listed) if not (REPO / name).exists()] == []
    modules = {str(path.relative_to(REPO)) for folder in ("plant", "mpc", "study")
               for path in (REPO / folder).rglob("*.py") if path.name != "__init__.py"}
    assert sorted(modules - listed) == []


@pytest.mark.parametrize("page", pages(), ids=page_id)
def test_every_link_reaches_its_page_and_heading(page):
    broken = []
    for target in links(page):
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            broken.append(f"{target}: no file")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"{target}: no heading #{anchor}")
    assert broken == []
