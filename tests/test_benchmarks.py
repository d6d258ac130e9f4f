"""benchmarks/compare.py: acstudy bench in this tree and in a given commit, interleaved."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

import compare  # noqa: E402

BENCH = """\
baseline             SC03 closed loop wall: median 0.013 s (min 0.013, max 0.015, n=3)
  per step, median [ms]: plant+loop 0.022
full [daqp]          SC03 closed loop wall: median 0.364 s (min 0.352, max 0.448, n=3); controller per step: median 0.545 ms, p95 0.667 ms
  per step, median [ms]: plant+loop 0.031, linearize 0.005, qp_build 0.480, solve 0.045
"""


def test_the_bench_lines_are_read_and_compared_as_medians_over_rounds():
    parsed = compare.parse_bench(BENCH)
    assert parsed == {"baseline": {"wall_s": 0.013}, "full": {"wall_s": 0.364, "step_ms": 0.545}}
    faster = {"baseline": {"wall_s": 0.010}, "full": {"wall_s": 0.182, "step_ms": 0.2725}}
    table = compare.compare([(parsed, faster), (parsed, parsed), (parsed, faster)])
    full_step = next(line for line in table if line.startswith("full") and "step_ms" in line)
    assert full_step.split()[-1] == "0.50x"   # median of (0.2725, 0.545, 0.2725) over 0.545


@pytest.mark.subprocess
@pytest.mark.skipif(not (REPO / ".git").exists(), reason="needs the git repository (a clone), not an unpacked copy")
def test_compare_runs_bench_in_a_worktree_of_the_commit_and_removes_it():
    done = subprocess.run([sys.executable, str(REPO / "benchmarks" / "compare.py"), "HEAD", "--cases", "baseline",
                           "--repeats", "1", "--rounds", "1"], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "commit" in done.stdout and any(line.startswith("baseline") and "wall_s" in line
                                           for line in done.stdout.splitlines()), done.stdout
    worktrees = subprocess.run(["git", "worktree", "list"], cwd=REPO, capture_output=True, text=True).stdout
    assert "acstudy-compare-" not in worktrees
    bad = subprocess.run([sys.executable, str(REPO / "benchmarks" / "compare.py"), "no-such-commit"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "'no-such-commit' is not a commit" in bad.stderr
