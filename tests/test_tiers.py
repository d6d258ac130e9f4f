"""The test tiers: ``pytest -m "not slow"`` (the fast tier) selects tests, every cause of
slowness registered in pyproject.toml implies ``slow`` (so the fast tier leaves it out), and
every slow test names its cause."""

from pathlib import Path

import pytest

from conftest import slowness_causes

TESTS = Path(__file__).resolve().parent


class Collected:
    """A plugin that keeps the items a session selected and those it deselected."""

    def __init__(self):
        self.selected, self.deselected = [], []

    def pytest_deselected(self, items):
        self.deselected.extend(items)

    def pytest_collection_finish(self, session):
        self.selected = list(session.items)


def test_the_fast_tier_selects_tests_and_leaves_out_every_cause_of_slowness(pytestconfig):
    causes = slowness_causes(pytestconfig)
    assert {"subprocess", "multiprocess", "browser", "compile", "fit"} <= causes
    tier = Collected()   # what `pytest -m "not slow"` runs, collected in this process
    code = pytest.main(["--collect-only", "-q", "-p", "no:cacheprovider", "-m", "not slow", str(TESTS)],
                       plugins=[tier])
    assert code == pytest.ExitCode.OK, code
    assert tier.selected and tier.deselected
    selected = {item.nodeid for item in tier.selected}
    for item in tier.selected + tier.deselected:
        marks = {mark.name for mark in item.iter_markers()}
        if marks & causes:
            assert "slow" in marks, f"{item.nodeid}: marked {sorted(marks & causes)}, but not slow"
        else:
            assert "slow" not in marks, f"{item.nodeid}: slow, but for none of the causes {sorted(causes)}"
        assert (item.nodeid in selected) == ("slow" not in marks), item.nodeid
