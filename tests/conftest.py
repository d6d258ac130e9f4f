"""Shared fixtures and the test tiers.

Fixtures: one baseline SC03 run per session (it takes ~0.1 s, but many tests read it), and one
finished clutch-only study per session that each test gets its own copy of.

Tiers: a test slow for a reason carries that reason's marker, a cause (registered in
pyproject.toml as implying slow), and the hook below marks every such test ``slow`` too: so
``pytest -m "not slow"`` is the fast tier and ``pytest`` runs everything.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from study.config import ResolvedConfig
from study.loop.build import run_one
from study.loop.closed_loop import metrics
from tests.cli_helpers import clutch_only_config, sample_and_run

#: The marker description that makes a registered marker a cause of slowness.
IMPLIES_SLOW = "(implies slow)"


def slowness_causes(config) -> set[str]:
    """The registered markers whose description says they imply ``slow``."""
    causes = set()
    for line in config.getini("markers"):
        name, _, description = line.partition(":")
        if IMPLIES_SLOW in description:
            causes.add(name.split("(")[0].strip())
    return causes


@pytest.hookimpl(tryfirst=True)   # before -m deselects by marker
def pytest_collection_modifyitems(config, items):
    causes = slowness_causes(config)
    for item in items:
        if any(item.get_closest_marker(cause) for cause in causes):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def default_config() -> ResolvedConfig:
    return ResolvedConfig()


@pytest.fixture(scope="session")
def baseline_run(default_config):
    traj = run_one(default_config, "baseline")
    return traj, metrics(traj)


@pytest.fixture(scope="session")
def clutch_only_study(tmp_path_factory) -> tuple[Path, Path]:
    """A finished 3-task study (baseline + 2 clutch-only samples, 30 s each), run once per session
    with one worker. Tests take a copy (:func:`clutch_only_finished`): they change what they get."""
    base = tmp_path_factory.mktemp("clutch-only-study")
    cfg, out = clutch_only_config(base), base / "study"
    sample_and_run(cfg, out)
    return cfg, out


@pytest.fixture
def clutch_only_finished(clutch_only_study, tmp_path) -> tuple[Path, Path]:
    """This test's own copy of :func:`clutch_only_study` (configuration and study folder, same
    names under ``tmp_path``; copying changes no byte the study's manifest covers)."""
    return copy_study(clutch_only_study, tmp_path)


def copy_study(built: tuple[Path, Path], into: Path) -> tuple[Path, Path]:
    """Copy a built (configuration folder, study folder) pair into ``into``, keeping their names."""
    cfg, out = built
    return Path(shutil.copytree(cfg, into / cfg.name)), Path(shutil.copytree(out, into / out.name))
