"""Shared fixtures: one baseline SC03 run per session (it takes ~0.1 s, but many tests read it)."""

from __future__ import annotations

import pytest

from plant.drive_cycle import sc03
from study.config import ResolvedConfig
from study.loop.build import run_one
from study.loop.closed_loop import metrics


@pytest.fixture(scope="session")
def default_config() -> ResolvedConfig:
    return ResolvedConfig()


@pytest.fixture(scope="session")
def baseline_run(default_config):
    traj = run_one(default_config, "baseline")
    return traj, metrics(traj)
