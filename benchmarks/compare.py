"""How fast is this tree against a given commit? ``acstudy bench`` in both, interleaved.

Checks the commit out into a temporary git worktree, then runs ``python -m study bench`` for the
cases in this tree and in the commit's, alternately, ``--rounds`` times each (this machine is
shared and its speed drifts; alternating puts both under the same drift), and prints per case
the median closed-loop wall time and controller time per step of each, and their ratio.

    python benchmarks/compare.py COMMIT [--cases baseline,full] [--repeats 5] [--rounds 3]

Each tree imports its own sources (``python -m study`` from its folder). A commit whose plant/
and mpc/ differ from this tree's compiles its kernels once (tens of seconds, numba's cache is
keyed by the sources); a run of the same sources reuses the compiled code. The worktree is
removed afterwards. docs/speed.md says how the figures it quotes were taken.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The lines of ``acstudy bench`` this reads: a case's closed-loop wall and controller medians.
WALL = re.compile(r"^(?P<case>\S+)(?: \[\w+\])?\s+\S+ closed loop wall: median (?P<wall>[\d.]+) s"
                  r"(?:.*controller per step: median (?P<step>[\d.]+) ms)?")


def parse_bench(text: str) -> dict[str, dict[str, float]]:
    """Case -> {"wall_s": ..., "step_ms": ... (SLMPC cases only)} from ``acstudy bench``'s output."""
    out = {}
    for line in text.splitlines():
        match = WALL.match(line)
        if match:
            entry = {"wall_s": float(match["wall"])}
            if match["step"]:
                entry["step_ms"] = float(match["step"])
            out[match["case"]] = entry
    return out


def bench(tree: Path, cases: str, repeats: int) -> dict[str, dict[str, float]]:
    done = subprocess.run([sys.executable, "-m", "study", "bench", "--cases", cases, "--repeats", str(repeats)],
                          cwd=tree, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(tree)})
    if done.returncode != 0:
        raise SystemExit(f"acstudy bench failed in {tree} (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return parse_bench(done.stdout)


def compare(rounds: list[tuple[dict, dict]]) -> list[str]:
    """The table: per case and measure, the commit's and this tree's medians over the rounds."""
    lines = [f"{'case':<24} {'measure':<8} {'commit':>10} {'this tree':>10} {'ratio':>7}"]
    cases = sorted({case for pair in rounds for side in pair for case in side})
    for case in cases:
        for measure, unit in (("wall_s", "s"), ("step_ms", "ms")):
            theirs = [r[0][case][measure] for r in rounds if measure in r[0].get(case, {})]
            ours = [r[1][case][measure] for r in rounds if measure in r[1].get(case, {})]
            if theirs and ours:
                a, b = statistics.median(theirs), statistics.median(ours)
                lines.append(f"{case:<24} {measure:<8} {a:>8.4g} {unit:<1} {b:>8.4g} {unit:<1} {b / a:>6.2f}x")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("commit", help="the commit (or branch, tag) to compare this tree against")
    parser.add_argument("--cases", default="baseline,full", help="acstudy bench --cases (default: baseline,full)")
    parser.add_argument("--repeats", type=int, default=5, help="acstudy bench --repeats per round (default 5)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per tree (default 3)")
    args = parser.parse_args(argv)
    resolved = subprocess.run(["git", "rev-parse", "--verify", f"{args.commit}^{{commit}}"], cwd=REPO,
                              capture_output=True, text=True)
    if resolved.returncode != 0:
        print(f"error: {args.commit!r} is not a commit of {REPO}", file=sys.stderr)
        return 2
    sha = resolved.stdout.strip()
    with tempfile.TemporaryDirectory(prefix="acstudy-compare-") as scratch:
        tree = Path(scratch) / sha[:12]
        subprocess.run(["git", "worktree", "add", "--detach", str(tree), sha], cwd=REPO, check=True,
                       capture_output=True)
        try:
            rounds = []
            for i in range(args.rounds):
                print(f"round {i + 1}/{args.rounds}: {sha[:12]}, then this tree", file=sys.stderr)
                rounds.append((bench(tree, args.cases, args.repeats), bench(REPO, args.cases, args.repeats)))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO, capture_output=True)
    print(f"medians over {args.rounds} rounds of acstudy bench --repeats {args.repeats}; "
          f"commit {sha[:12]} against this tree ({REPO}):")
    print("\n".join(compare(rounds)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
