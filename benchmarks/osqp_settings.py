"""How fast can OSQP solve the default full-control QPs, whatever its settings?

Runs full control on SC03 (the default configuration), keeps every step's QP, then re-solves
the sequence (in-place updates and warm starts, as the controller does) with OSQP under several
settings, and reports per setting the median ADMM iterations, the median and mean time inside
OSQP's C code (``info.run_time``: update, iterations and polishing) and the largest distance of
its solutions from DAQP's active-set solutions of the same QPs. docs/speed.md
quotes it: no setting that keeps the solutions brings OSQP under the 0.1-ms controller target.

    python benchmarks/osqp_settings.py [--scenario full]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np
import osqp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mpc.solver import DAQPAdapter, OSQPAdapter  # noqa: E402
from study.config import ResolvedConfig  # noqa: E402
from study.loop.build import make_controller, make_plant  # noqa: E402
from study.loop.closed_loop import closed_loop  # noqa: E402

#: The settings tried besides the defaults (each on top of mpc.toml's solver section).
#: ``warm_start_solution`` is not an OSQP setting: each solve starts from the last step's
#: (polished) solution and duals instead of OSQP's own last iterate.
VARIANTS = ({}, {"check_termination": 5}, {"check_termination": 5, "adaptive_rho": False},
            {"check_termination": 5, "alpha": 1.8}, {"check_termination": 1},
            {"check_termination": 1, "adaptive_rho": False}, {"rho": 1.0}, {"rho": 0.01}, {"scaling": 1},
            {"warm_start_solution": True}, {"warm_start_solution": True, "check_termination": 1, "adaptive_rho": False},
            {"polishing": False}, {"eps_abs": 1e-4, "eps_rel": 1e-4})


class Recording:
    """The controller, keeping each step's QP."""

    def __init__(self, controller):
        self.controller, self.qps = controller, []
        self.name = controller.name

    def reset(self):
        self.controller.reset()

    def step(self, m):
        out = self.controller.step(m)
        self.qps.append(self.controller.last_qp)
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="full", choices=("clutch-only", "full", "full-setpoint"))
    args = parser.parse_args()
    config = ResolvedConfig()
    recording = Recording(make_controller(config, args.scenario))
    closed_loop(make_plant(config), recording, config.cycle, config.run_length_s())
    qps, layout, solver = recording.qps, recording.controller.layout, config.mpc.solver
    reference = []
    daqp = DAQPAdapter(layout, solver)
    for qp in qps:
        daqp.load(qp)
        reference.append(daqp.solve().z)
    pattern = OSQPAdapter(layout, solver)   # the structural sparsity the controller uses
    print(f"{len(qps)} {args.scenario} QPs of SC03: {layout.n_z} variables, {layout.n_rows} rows")
    for variant in VARIANTS:
        settings = dict(verbose=False, warm_starting=True, polishing=solver.polishing, eps_abs=solver.eps_abs,
                        eps_rel=solver.eps_rel, max_iter=solver.max_iter)
        settings.update(variant)
        from_solution = settings.pop("warm_start_solution", False)
        workspace, iterations, run_ms, distance, last = None, [], [], 0.0, None
        for qp, z_ref in zip(qps, reference):
            p, a = pattern.matrices(qp)
            if workspace is None:
                workspace = osqp.OSQP()
                workspace.setup(p, qp.q, a, qp.l, qp.u, **settings)
            else:
                workspace.update(q=qp.q, l=qp.l, u=qp.u, Px=p.data, Ax=a.data)
                if from_solution:
                    workspace.warm_start(x=last[0], y=last[1])
            result = workspace.solve(raise_error=False)
            last = (np.array(result.x), np.array(result.y))
            iterations.append(result.info.iter)
            run_ms.append(1e3 * result.info.run_time)
            distance = max(distance, float(np.max(np.abs(np.asarray(result.x) - z_ref))))
        label = ", ".join(f"{k}={v}" for k, v in variant.items()) or "mpc.toml's settings"
        print(f"{label:<44} iterations median {statistics.median(iterations):4.0f}  C time median "
              f"{statistics.median(run_ms):.3f} ms, mean {statistics.mean(run_ms):.3f} ms  "
              f"largest distance from DAQP {distance:.1e}")


if __name__ == "__main__":
    main()
