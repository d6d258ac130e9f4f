"""The QP: independent solve, exact vs relaxed clutch, discretization, structure, fallbacks."""

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from mpc.controller import SLMPCController
from mpc.linearization import Linearization
from mpc.parameters import MPCConfig
from mpc.qp import discretize, objective
from plant.configuration import from_mapping
from plant.drive_cycle import sc03
from plant.interface import Measurements
from plant.parameters import BaselineLogic


#: The default formulation (60-s horizon, move blocking, cost terms) with the paper's model:
#: these tests draw random, mutually inconsistent measurements, which only the paper's model
#: (pressures alone) takes as a state. The structured default is tested on plant data below.
PAPER_MODEL = dataclasses.replace(
    MPCConfig(), model=dataclasses.replace(MPCConfig().model, structure="paper", identified=False),
    horizon=dataclasses.replace(MPCConfig().horizon, discretization="euler", free_response="linear",
                                clutch_response="linear"))   # the successive linearization's own prediction


def controller(scenario="full", clutch="relaxed", config=None, **weights):
    cfg = config or PAPER_MODEL
    if weights:
        cfg = dataclasses.replace(cfg, weights=dataclasses.replace(cfg.weights, **weights))
    return SLMPCController(cfg, scenario=scenario, clutch=clutch, reference_c=4.0,
                           refrigerant="R134a", baseline_logic=BaselineLogic())


def random_measurements(rng):
    return Measurements(
        time_s=0.0, evaporator_air_out_k=rng.uniform(274, 300), total_power_w=rng.uniform(200, 4000),
        condenser_pressure_kpa=rng.uniform(900, 2600), evaporator_pressure_kpa=rng.uniform(200, 500),
        refrigerant_flow_kg_per_s=rng.uniform(0.01, 0.07), evaporator_air_flow_m3_per_s=0.11,
        condenser_air_in_k=rng.uniform(308, 315), evaporator_air_in_k=rng.uniform(295, 315),
        condenser_inlet_enthalpy_j_per_kg=rng.uniform(4.2e5, 4.6e5), vehicle_speed_mps=rng.uniform(0, 25),
        compressor_inlet_enthalpy_j_per_kg=rng.uniform(3.98e5, 4.15e5))


def kkt_resolve(qp, z_osqp, y_osqp):
    """Re-solve the QP densely (numpy) on the active set OSQP reports, then certify optimality.

    Active rows are those within 1e-6 of a bound with a non-negligible multiplier. The dense
    equality-constrained KKT system gives z and multipliers nu; the solution is optimal for
    the full QP iff it is primal feasible and nu has the right sign on every active row
    (nu >= 0 on upper, <= 0 on lower bounds, OSQP's convention P z + q + A' nu = 0).
    """
    Az = qp.A @ z_osqp
    scale = max(1.0, np.max(np.abs(y_osqp)))
    upper = [i for i in range(len(qp.u)) if np.isfinite(qp.u[i]) and abs(Az[i] - qp.u[i]) < 1e-6 and y_osqp[i] > 1e-9 * scale]
    lower = [i for i in range(len(qp.l)) if np.isfinite(qp.l[i]) and abs(Az[i] - qp.l[i]) < 1e-6 and y_osqp[i] < -1e-9 * scale
             and i not in upper]
    active = upper + lower
    n, k = len(qp.q), len(active)
    Aa = qp.A[active]
    b = np.array([qp.u[i] for i in upper] + [qp.l[i] for i in lower])
    kkt = np.block([[qp.P, Aa.T], [Aa, np.zeros((k, k))]])
    sol = np.linalg.solve(kkt, np.concatenate([-qp.q, b]))
    z, nu = sol[:n], sol[n:]
    Az = qp.A @ z
    assert np.all(Az >= qp.l - 1e-7) and np.all(Az <= qp.u + 1e-7), "dense KKT point infeasible"
    assert np.all(nu[:len(upper)] >= -1e-7 * scale) and np.all(nu[len(upper):] <= 1e-7 * scale), "wrong multiplier sign"
    return z


PAPER_MPC = from_mapping(MPCConfig, __import__("tomllib").loads(
    (__import__("pathlib").Path(__file__).parents[1] / "configs" / "paper" / "mpc.toml").read_text()))


@pytest.mark.parametrize("scenario", ["clutch-only", "full"])
def test_qp_solution_matches_an_independent_solve(scenario):
    """The paper's QP (positive definite): the same minimiser as a dense KKT solve."""
    rng = np.random.default_rng(7)
    for _ in range(12):
        weights = dict(k_tair=rng.uniform(1, 50), k_w=rng.uniform(1, 50), k_dpic=rng.uniform(1, 1000))
        ctl = controller(scenario, config=PAPER_MPC, **weights)
        ctl.last_applied = np.array([rng.integers(0, 2), rng.uniform(0, 1), rng.uniform(0, 1)], dtype=float)
        m = random_measurements(rng)
        qp, _ = ctl.build(m)
        ctl.solver.load(qp)
        sol = ctl.solver.solve()
        assert sol.ok, sol.status
        z_ref = kkt_resolve(qp, sol.z, sol.dual)
        # Same optimum: objective to 1e-6 relative, moves to 1e-6 absolute (fractions).
        assert objective(qp, sol.z) == pytest.approx(objective(qp, z_ref), rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(sol.z[:-2], z_ref[:-2], atol=1e-6)


@pytest.mark.parametrize("scenario", ["clutch-only", "full"])
def test_default_blocked_qp_optimum_matches_an_independent_solver(scenario):
    """The default 60-step, move-blocked QP (its Hessian may be singular, so the minimiser need
    not be unique): the backend's optimal value equals scipy's SLSQP from its own start (zero
    moves), which shares no code with OSQP or DAQP and needs no positive definite Hessian; its
    point is checked feasible. (scipy's trust-constr checked the same in ~12 s a QP; SLSQP takes
    milliseconds, and on these QPs agreed with DAQP to 2e-15 relative when measured.)"""
    from scipy.optimize import minimize
    rng = np.random.default_rng(3)
    for _ in range(3):
        weights = dict(k_tair=rng.uniform(1, 50), k_w=rng.uniform(1, 50), k_dpic=rng.uniform(1, 1000))
        ctl = controller(scenario, **weights)
        ctl.last_applied = np.array([rng.integers(0, 2), rng.uniform(0, 1), rng.uniform(0, 1)], dtype=float)
        qp, _ = ctl.build(random_measurements(rng))
        ctl.solver.load(qp)
        sol = ctl.solver.solve()
        assert sol.ok, sol.status
        # l <= A z <= u as G z >= h over the finite bounds; the cost scaled to O(1) for SLSQP's
        # line search (the scale changes no minimiser).
        upper, lower = np.isfinite(qp.u), np.isfinite(qp.l)
        G = np.vstack([-qp.A[upper], qp.A[lower]])
        h = np.concatenate([-qp.u[upper], qp.l[lower]])
        scale = max(1.0, np.max(np.abs(qp.P)))
        ref = minimize(lambda z: (0.5 * z @ qp.P @ z + qp.q @ z) / scale, np.zeros(len(qp.q)),
                       jac=lambda z: (qp.P @ z + qp.q) / scale, method="SLSQP",
                       constraints=[{"type": "ineq", "fun": lambda z: G @ z - h, "jac": lambda z: G}],
                       options={"ftol": 1e-15, "maxiter": 1000})
        assert ref.success, ref.message
        assert np.all(G @ ref.x >= h - 1e-9), "SLSQP's point is infeasible"
        best = objective(qp, ref.x)
        assert objective(qp, sol.z) == pytest.approx(best, rel=1e-5, abs=1e-5)


def test_move_blocked_qp_with_single_step_blocks_equals_the_unblocked_one():
    base = controller("full", config=PAPER_MPC)
    cfg = dataclasses.replace(PAPER_MPC, horizon=dataclasses.replace(PAPER_MPC.horizon, move_blocks=(1, 1)))
    blocked = controller("full", config=cfg)
    assert blocked.layout == base.layout
    rng = np.random.default_rng(9)
    for _ in range(5):
        m = random_measurements(rng)
        last = np.array([1.0, rng.uniform(0, 1), rng.uniform(0, 1)])
        base.last_applied, blocked.last_applied = last.copy(), last.copy()
        qa, _ = base.build(m)
        qb, _ = blocked.build(m)
        for name in ("P", "q", "A", "l", "u"):
            np.testing.assert_array_equal(getattr(qa, name), getattr(qb, name))


def test_move_blocks_hold_each_move_over_its_block():
    from mpc.layout import Layout
    layout = Layout.blocked((0, 1, 2), 20, (1, 2, 4, 13), pressure_every=5)
    assert layout.move_times == (0, 1, 3, 7) and layout.n_moves == 12
    m = layout.cumulative_moves()
    # The fan input at step 5 carries the moves made at 0, 1 and 3, not the one at 7.
    assert [m[5, 1, layout.move_index(j, 1)] for j in range(4)] == [1.0, 1.0, 1.0, 0.0]
    assert layout.pressure_steps == (0, 1, 2, 3, 4, 9, 14, 19)
    with pytest.raises(ValueError, match="move times"):
        Layout((0,), 5, (0, 6))


def test_exact_clutch_is_never_worse_than_relaxed_and_rounded():
    rng = np.random.default_rng(11)
    for _ in range(20):
        weights = dict(k_tair=rng.uniform(1, 50), k_w=rng.uniform(1, 50), k_dpic=rng.uniform(1, 1000))
        relaxed, exact = controller("full", "relaxed", **weights), controller("full", "exact", **weights)
        last = np.array([rng.integers(0, 2), rng.uniform(0, 1), rng.uniform(0, 1)], dtype=float)
        relaxed.last_applied, exact.last_applied = last.copy(), last.copy()
        m = random_measurements(rng)
        qp, u_op = relaxed.build(m)
        relaxed.solver.load(qp)
        rounded_cost = relaxed.rounded_objective(qp, relaxed.solver.solve().z)
        ok, _, z = exact._solve_exact(qp, u_op)   # loads the QP itself
        assert ok
        assert objective(qp, z) <= rounded_cost + 1e-6 * max(1.0, abs(rounded_cost))


@pytest.mark.parametrize("horizon", ["paper", "blocked"])
def test_compiled_exact_clutch_only_is_the_cheapest_pattern_by_enumeration(horizon):
    """The compiled exact clutch of clutch-only control picks, among all 2^n clutch patterns,
    the one an independent enumeration finds cheapest: each pattern's moves, its least slacks
    (:func:`mpc.qp.minimal_slack`) and J(z) by numpy; pressure-forced slacks included."""
    import itertools
    from mpc.qp import minimal_slack
    rng = np.random.default_rng(17)
    cfg = PAPER_MODEL   # six blocked moves (64 patterns) over 60 steps; the paper's: 2 moves over 10
    if horizon == "paper":
        cfg = dataclasses.replace(cfg, horizon=dataclasses.replace(cfg.horizon, prediction_steps=10, control_steps=2,
                                                                   move_blocks=()))
    tight = dataclasses.replace(cfg, constraints=dataclasses.replace(cfg.constraints, condenser_pressure_max_kpa=1500.0))
    forced = 0
    for trial in range(30):
        base = tight if trial % 3 == 0 else cfg
        weights = dict(k_tair=rng.uniform(1, 50), k_w=rng.uniform(1, 50), k_dpic=rng.uniform(1, 1000))
        ctl = controller("clutch-only", "exact", config=base, **weights)
        ctl.last_applied = np.array([float(rng.integers(0, 2)), rng.uniform(0, 1), rng.uniform(0, 1), 0.0])
        qp, u_op = ctl.build(random_measurements(rng))
        ok, _, z = ctl._solve_exact(qp, u_op)
        costs = []
        for pattern in itertools.product((0.0, 1.0), repeat=ctl.layout.control_steps):
            moves = np.zeros(ctl.layout.n_z)
            moves[ctl._clutch_moves] = np.diff(np.concatenate([[u_op[0]], pattern]))
            costs.append(objective(qp, minimal_slack(qp, ctl.layout, moves)))
        best = int(np.argmin(costs))
        levels = u_op[0] + np.cumsum(z[ctl._clutch_moves])
        assert ok and objective(qp, z) == pytest.approx(costs[best], rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(z, minimal_slack(qp, ctl.layout, z), rtol=1e-13, atol=1e-15)
        assert set(np.round(levels, 12)) <= {0.0, 1.0}
        forced += bool(np.any(z[ctl._slack_columns] > 0))
    assert forced >= 3   # the tight condenser bound makes some patterns pay slack


def test_exact_clutch_only_on_non_finite_qp_data_is_a_failed_solve():
    """NaN or infinite QP data gives no cheapest pattern: the step is a failed solve that holds
    the last input (as OSQP's and DAQP's failures are), never a 'solved' zero move; a NaN
    pressure bound too, which a max over the rows would silently skip."""
    rng = np.random.default_rng(5)
    ctl = controller("clutch-only", "exact")
    qp, u_op = ctl.build(random_measurements(rng))
    assert ctl._solve_exact(qp, u_op)[0]
    row = ctl.builder.pressure_rows[3, 0]
    lower_nan, a_inf, p_nan = qp.l.copy(), qp.A.copy(), qp.P.copy()
    lower_nan[row] = np.nan
    a_inf[row, ctl._clutch_moves[-1]] = np.inf
    p_nan[-1, -1] = np.nan
    for broken in (qp._replace(q=np.full_like(qp.q, np.nan)), qp._replace(constant=np.inf),
                   qp._replace(P=p_nan), qp._replace(l=lower_nan), qp._replace(A=a_inf)):
        ok, status, z = ctl._solve_exact(broken, u_op)
        assert not ok and z is None and "non-finite" in status
    ctl.reset()
    ctl.last_applied = np.array([1.0, 0.5, 0.5, 0.0])
    ctl.build = lambda m: (qp._replace(q=np.full_like(qp.q, np.nan)), u_op)
    commands, status = ctl.step(random_measurements(rng))
    assert status.qp_failed and commands.clutch_command == 1


def test_zoh_is_exact_and_euler_is_first_order():
    a = np.array([[-0.2, 0.05], [0.1, -0.5]])
    b = np.array([[1.0, 0.0, 2.0], [0.0, -1.0, 0.5]])
    f = np.array([0.3, -0.2])
    lin = Linearization(f, np.zeros(2), a, b, np.zeros((2, 2)), np.zeros((2, 3)))
    du = np.array([0.5, 0.2, -0.1])
    a_d, b_d, d = discretize(lin, 1.0, "zoh")
    # Closed form for invertible A (eq. A9): x1 = A^-1 (e^A - I)(B du + f).
    exact = np.linalg.solve(a, (expm(a) - np.eye(2)) @ (b @ du + f))
    np.testing.assert_allclose(a_d @ np.zeros(2) + b_d @ du + d, exact, rtol=1e-12)
    a_e, b_e, d_e = discretize(lin, 1e-3, "euler")
    a_z, b_z, d_z = discretize(lin, 1e-3, "zoh")
    np.testing.assert_allclose(b_e @ du + d_e, b_z @ du + d_z, rtol=1e-3)
    np.testing.assert_allclose(a_e, np.eye(2) + 1e-3 * a)


def test_sparsity_pattern_is_structural():
    ctl = controller("full")
    p_mask, a_mask = ctl.layout.structural_masks()
    rng = np.random.default_rng(5)
    m = random_measurements(rng)
    ctl.last_applied = np.array([0.0, 0.0, 0.0])  # pi_c = 0: the power row of C is exactly zero
    qp, _ = ctl.build(m)
    assert not np.any(qp.A[~a_mask]) and not np.any(np.triu(qp.P)[~p_mask])
    ctl.solver.load(qp)
    assert ctl.solver.solve().ok
    ctl.last_applied = np.array([1.0, 0.7, 0.4])
    qp2, _ = ctl.build(m)
    ctl.solver.load(qp2)  # in-place update on the same pattern
    assert ctl.solver.solve().ok


def run_mpc(scenario, clutch="relaxed", mpc_overrides=None, plant_overrides=None, weights=None, seconds=596):
    from study.config import ResolvedConfig
    from study.loop.build import run_one
    from plant.parameters import PlantConfig
    plant = from_mapping(PlantConfig, plant_overrides or {"simulation": {"run_length_s": seconds}})
    cfg = ResolvedConfig(plants={"external": plant}, mpc=from_mapping(MPCConfig, mpc_overrides or {}))
    return run_one(cfg, scenario, clutch, weights)


@pytest.mark.parametrize("scenario, clutch", [("full", "relaxed"), ("full", "exact"), ("clutch-only", "exact")])
def test_applied_inputs_respect_hard_bounds(scenario, clutch):
    df = run_mpc(scenario, clutch, seconds=200).to_frame()
    assert set(df.clutch_command.unique()) <= {0.0, 1.0}
    for col in ("fan_speed_command", "ags_command"):
        assert df[col].between(0.0, 1.0).all()
    assert df.qp_failed.sum() == 0


def test_soft_pressure_bound_yields_only_when_forced_and_is_reported():
    from study.loop.closed_loop import metrics
    free = metrics(run_mpc("full", seconds=200))
    assert free["slack_steps"] <= 5
    # A condenser bound the plant cannot meet: slack is used and reported; the QPs stay
    # feasible (an odd ill-conditioned one may end inaccurate and falls back, as designed).
    forced = metrics(run_mpc("full", mpc_overrides={"constraints": {"condenser_pressure_max_kpa": 1000.0}}, seconds=200))
    assert forced["slack_steps"] > 20 and forced["max_slack_kpa"] > 50
    assert forced["qp_failures"] <= 0.02 * 200


def test_failed_solves_hold_the_last_input_and_are_counted():
    """OSQP (selectable) capped at 10 iterations fails most solves; the loop holds the last input."""
    traj = run_mpc("full", mpc_overrides={"solver": {"backend": "osqp", "max_iter": 10, "polishing": False, "eps_abs": 1e-12, "eps_rel": 1e-12}}, seconds=60)
    df = traj.to_frame()
    failed = df[df.qp_failed == 1]
    assert len(failed) > 30  # the run goes on
    for k in failed.index[failed.index > 0]:
        assert df.clutch_command[k] == df.clutch_command[k - 1]
        assert df.ags_command[k] == df.ags_command[k - 1]
    assert (failed.solver_status != "solved").all()


def test_raising_k_dpic_lowers_clutch_frequency():
    from study.loop.closed_loop import metrics
    paper = {"horizon": {"prediction_steps": 10, "control_steps": 2, "move_blocks": [],
                         "pressure_check_every_steps": 1}, "solver": {"clutch_rounding": "threshold"}}
    freq = [metrics(run_mpc("clutch-only", mpc_overrides=paper, weights={"k_tair": 25, "k_w": 25, "k_dpic": k}))["clutch_changes_per_min"]
            for k in (1.0, 30.0, 1000.0)]
    assert freq[0] > freq[1] > freq[2]
    # The paper's rounding on the default 60-step horizon and prediction: the clutch cycles at a
    # small K_dpic and not at a large one.
    freq = [metrics(run_mpc("clutch-only", mpc_overrides={"solver": {"clutch_rounding": "threshold"}},
                            weights={"k_tair": 10, "k_w": 10, "k_dpic": k}))["clutch_changes_per_min"]
            for k in (1.0, 100.0)]
    assert freq[0] > 0.0 and freq[1] == 0.0
    # Sum-up rounding (the default): the frequency falls along K_dpic over decades, to none.
    freq = [metrics(run_mpc("clutch-only", mpc_overrides={"solver": {"clutch_rounding": "sum-up"}},
                            weights={"k_tair": 10, "k_w": 10, "k_dpic": k}))["clutch_changes_per_min"]
            for k in (1.0, 100.0, 1e4, 1e6)]
    assert freq[0] > freq[1] > freq[2] > freq[3] and freq[3] < 1.0


def test_condensed_prediction_equals_stepping_the_linear_model():
    from mpc.qp import predict
    rng = np.random.default_rng(4)
    ctl = controller("full")
    for _ in range(5):
        m = random_measurements(rng)
        x0 = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
        u_op = np.array([1.0, rng.uniform(0, 1), rng.uniform(0, 1)])
        lin = ctl.model.evaluate(x0, u_op, m.theta)
        a_d, b_d, d = discretize(lin, 1.0, "euler")
        X, Y = predict(a_d, b_d, d, lin, ctl.layout, ctl.moves)
        z = rng.uniform(-0.3, 0.3, ctl.layout.n_z)
        zc = np.append(z, 1.0)
        dx = np.zeros(2)
        for i in range(ctl.layout.prediction_steps):
            du = ctl.moves[i] @ z                     # cumulative move held after Nc
            dx = a_d @ dx + b_d @ du + d              # deviation form of eq. (A11)
            np.testing.assert_allclose(X[i] @ zc, dx, rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(Y[i] @ zc, lin.g + lin.C @ dx + lin.D @ du, rtol=1e-10, atol=1e-7)


def test_speed_preview_prediction_equals_stepping_with_the_previewed_speed():
    from mpc.qp import add_speed_preview, discretize_speed, predict
    rng = np.random.default_rng(6)
    ctl = controller("full")
    for method in ("euler", "zoh"):
        m = random_measurements(rng)
        x0 = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
        u_op = np.array([1.0, rng.uniform(0, 1), rng.uniform(0, 1)])
        lin = ctl.model.evaluate(x0, u_op, m.theta)
        a_d, b_d, d = discretize(lin, 1.0, method)
        e_d = discretize_speed(lin, 1.0, method)
        n_p = ctl.layout.prediction_steps
        dv = rng.uniform(-5, 5, n_p)
        X, Y = predict(a_d, b_d, d, lin, ctl.layout, ctl.moves)
        add_speed_preview(X, Y, a_d, e_d, lin, dv)
        z = rng.uniform(-0.3, 0.3, ctl.layout.n_z)
        zc = np.append(z, 1.0)
        dx = np.zeros(2)
        for i in range(n_p):
            du = ctl.moves[i] @ z
            dx = a_d @ dx + b_d @ du + e_d * dv[i] + d
            np.testing.assert_allclose(X[i] @ zc, dx, rtol=1e-9, atol=1e-8)
            np.testing.assert_allclose(Y[i] @ zc, lin.g + lin.C @ dx + lin.D @ du + lin.F * dv[i], rtol=1e-9, atol=1e-6)
    # ZOH of the speed column matches the matrix exponential of the augmented system.
    lin = Linearization(np.zeros(2), np.zeros(2), np.array([[-0.2, 0.05], [0.1, -0.5]]), np.zeros((2, 3)),
                        np.zeros((2, 2)), np.zeros((2, 3)), np.array([0.3, -0.1]), np.zeros(2))
    exact = np.linalg.solve(lin.A, (expm(lin.A) - np.eye(2)) @ lin.E)
    np.testing.assert_allclose(discretize_speed(lin, 1.0, "zoh"), exact, rtol=1e-12)


def test_speed_preview_needs_the_cycle():
    cfg = dataclasses.replace(PAPER_MODEL, horizon=dataclasses.replace(PAPER_MODEL.horizon, speed_preview=True))
    with pytest.raises(ValueError, match="speed_preview"):
        controller("full", config=cfg)
    ctl = SLMPCController(cfg, scenario="full", clutch="relaxed", reference_c=4.0, refrigerant="R134a",
                          baseline_logic=BaselineLogic(), preview_speeds_mps=np.arange(30.0))
    m = random_measurements(np.random.default_rng(1))._replace(time_s=25.0, vehicle_speed_mps=25.0)
    dv = ctl.speed_deviation(m)
    assert len(dv) == ctl.layout.prediction_steps and list(dv[:5]) == [0, 1, 2, 3, 4] and dv[-1] == 4.0


DAQP = dataclasses.replace(MPCConfig().solver, backend="daqp")


@pytest.mark.parametrize("formulation", ["paper", "default"])
def test_daqp_backend_gives_osqps_solutions(formulation):
    """[solver] backend = "daqp": the same minimiser as OSQP (polished) and as a dense KKT
    solve on its own active set, on the paper's QPs and the default move-blocked ones."""
    rng = np.random.default_rng(11)
    base = PAPER_MPC if formulation == "paper" else PAPER_MODEL
    for _ in range(8):
        weights = dict(k_tair=rng.uniform(1, 50), k_w=rng.uniform(1, 50), k_dpic=rng.uniform(1, 1000))
        last = np.array([rng.integers(0, 2), rng.uniform(0, 1), rng.uniform(0, 1)], dtype=float)
        m = random_measurements(rng)
        solutions = []
        for cfg in (base, dataclasses.replace(base, solver=dataclasses.replace(base.solver, backend="daqp"))):
            ctl = controller("full", config=cfg, **weights)
            ctl.last_applied = last.copy()
            qp, _ = ctl.build(m)
            ctl.solver.load(qp)
            solutions.append(ctl.solver.solve())
        osqp_sol, daqp_sol = solutions
        assert daqp_sol.ok, daqp_sol.status
        assert objective(qp, daqp_sol.z) == pytest.approx(objective(qp, osqp_sol.z), rel=1e-7, abs=1e-7)
        if formulation == "paper":   # positive definite: a unique minimiser
            np.testing.assert_allclose(daqp_sol.z, kkt_resolve(qp, daqp_sol.z, daqp_sol.dual), atol=1e-7)
            np.testing.assert_allclose(daqp_sol.z[:-4], osqp_sol.z[:-4], atol=1e-5)


@pytest.mark.parametrize("scenario", ["full", "clutch-only"])
def test_osqp_stays_a_checked_path_beside_the_default_daqp(scenario):
    """DAQP is the default solver; OSQP, the reference it is checked against, runs the same SC03
    closed loop to the same metrics. Measured at the default weights (K_dpi_c 1e6, which weighs the
    clutch's move some 500 times the fan's): the worst relative difference is 1.0e-7, in the AGS's
    travel (OSQP's 1e-6 tolerance on a stiffer QP; 1.2e-11 at K_dpi_c 100), 1.3e-8 in the fan's
    energy, 5e-11 in the total, none in clutch changes. The tolerance: 1e-6 relative (OSQP's own
    eps), 1e-9 absolute for values near zero."""
    from study.config import ResolvedConfig
    from study.loop.build import run_one
    from study.loop.closed_loop import metrics
    cfg = ResolvedConfig()
    assert cfg.mpc.solver.backend == "daqp"
    on_osqp = dataclasses.replace(cfg, mpc=dataclasses.replace(
        cfg.mpc, solver=dataclasses.replace(cfg.mpc.solver, backend="osqp")))
    daqp, osqp = metrics(run_one(cfg, scenario)), metrics(run_one(on_osqp, scenario))
    assert daqp["qp_failures"] == osqp["qp_failures"] == 0
    for key, value in daqp.items():
        if key in ("wall_time_s", "controller_time_median_ms", "controller_time_p95_ms"):
            continue  # wall-clock figures, not results
        assert osqp[key] == pytest.approx(value, rel=1e-6, abs=1e-9, nan_ok=True), key


@pytest.mark.parametrize("scenario", ["full", "full-setpoint"])
def test_structured_default_qps_on_plant_data_solve_alike_in_both_backends(scenario):
    """The default controller (identified structured model) on measurements of a real run:
    every sampled QP solves, and OSQP and DAQP reach the same optimum."""
    from study.config import ResolvedConfig
    from study.analyses.prediction_errors import Recorder
    from study.loop.closed_loop import closed_loop
    from plant.baseline import BaselineController
    from plant.vehicle import VehiclePlant
    cfg = ResolvedConfig()
    plant = cfg.plants["external"]
    recorder = Recorder(BaselineController(plant.baseline))
    closed_loop(VehiclePlant(plant), recorder, cfg.cycle, 200)
    mpc = cfg.mpc_for("external")
    osqp_ctl = SLMPCController(mpc, scenario=scenario, clutch="relaxed", reference_c=4.0,
                               refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline)
    daqp_ctl = SLMPCController(dataclasses.replace(mpc, solver=DAQP), scenario=scenario, clutch="relaxed",
                               reference_c=4.0, refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline)
    for k, m in enumerate(recorder.measurements):
        qp, _ = osqp_ctl.build(m)
        qp2, _ = daqp_ctl.build(m)
        if k % 20:
            continue
        osqp_ctl.solver.load(qp)
        daqp_ctl.solver.load(qp2)
        a, b = osqp_ctl.solver.solve(), daqp_ctl.solver.solve()
        assert a.ok and b.ok, (k, a.status, b.status)
        assert objective(qp2, b.z) == pytest.approx(objective(qp, a.z), rel=1e-6, abs=1e-6)


def assert_one_call_step_is_the_staged_one(ctl, m, integrator, u_op):
    """QPBuilder.build_measured (the controller's one compiled call) against the staged path:
    rollout_start's estimate, the model's evaluate, the output bias, discretize() and build()."""
    from mpc.rollout import rollout_start
    one, x_one = ctl.builder.build_measured(ctl.model, np.array(m, dtype=float), integrator or 0.0, u_op,
                                            ctl.reference_k, True)
    start = rollout_start(ctl.model, m, integrator, u_op, False)
    lin = start.evaluate(start.x0, u_op)
    bias = (m.evaporator_air_out_k - lin.g[0], m.total_power_w - lin.g[1])
    h = ctl.config.horizon
    a_d, b_d, d = discretize(lin, h.sample_time_s, h.discretization)
    np.testing.assert_array_equal(x_one, start.x0)
    assert_same_qp(one, ctl.builder.build(lin, start.x0, u_op, ctl.reference_k, a_d, b_d, d, bias))


def assert_rollout_step_is_the_staged_one(ctl, m, integrator, u_op, clutch_rollout):
    """QPBuilder.build_rollout (the default controller's one compiled call) against the staged
    path: rollout_start's estimate, the output bias, the free rollout, the switched clutch's
    effect, discretize() and build() with them."""
    from mpc.rollout import clutch_switch_effect, rollout, rollout_start
    one, x_one = ctl.builder.build_rollout(ctl.model, np.array(m, dtype=float), integrator, u_op,
                                           ctl.reference_k, True, clutch_rollout)
    start = rollout_start(ctl.model, m, integrator, u_op, False)
    lin = start.evaluate(start.x0, u_op)
    bias = (m.evaporator_air_out_k - lin.g[0], m.total_power_w - lin.g[1])
    h = ctl.config.horizon
    a_d, b_d, d = discretize(lin, h.sample_time_s, h.discretization)
    start.output_bias = np.asarray(bias)
    held = np.tile(u_op, (ctl.layout.prediction_steps, 1))
    free = rollout(start, held, h.sample_time_s)
    effect = clutch_switch_effect(start, held, free, h.sample_time_s) if clutch_rollout else None
    np.testing.assert_array_equal(x_one, start.x0)
    assert_same_qp(one, ctl.builder.build(lin, start.x0, u_op, ctl.reference_k, a_d, b_d, d, bias, None, free, effect))


def assert_same_qp(one, other):
    """Two QPs equal bit for bit."""
    for name in ("P", "q", "A", "l", "u"):
        np.testing.assert_array_equal(getattr(one, name), getattr(other, name))
    assert one.constant == other.constant


def test_fan_and_ags_move_weights_count_per_unit_of_k_w():
    """weights.move_weight_reference_k_w: the continuous inputs' move rows weigh k_d* K_W / ref
    (0 keeps them fixed); the clutch's K_dpic is one of the study's knobs and never scales."""
    for k_w, reference, factor in ((3.1, 10.0, 0.31), (35.0, 10.0, 3.5), (3.1, 0.0, 1.0)):
        cfg = dataclasses.replace(PAPER_MODEL, weights=dataclasses.replace(
            PAPER_MODEL.weights, k_w=k_w, k_dfan=2000.0, k_dags=500.0, k_dpic=100.0,
            move_weight_reference_k_w=reference))
        ctl = controller("full", config=cfg)
        lay, b = ctl.layout, ctl.builder
        first_move_row = 4 * lay.prediction_steps + 3 * lay.prediction_steps   # after stage and magnitude rows
        for j in range(lay.control_steps):
            for k, expected in ((0, 100.0), (1, 2000.0 * factor), (2, 500.0 * factor)):
                assert b.weights[first_move_row + lay.move_index(j, k)] == pytest.approx(expected, rel=1e-12)


def test_setpoint_move_weight_counts_per_k_w_or_per_k_tair():
    """weights.setpoint_move_weight_reference_k_tair: 0 (the default) weighs the set-point's
    moves k_dsetpoint K_W / move_weight_reference_k_w, as the fan's; above 0, k_dsetpoint K_Tair /
    the reference, whatever K_W (the fan's still per K_W)."""
    from mpc.layout import SETPOINT
    for k_tair, k_w, reference, setpoint_factor in ((30.0, 3.1, 0.0, 0.31), (30.0, 3.1, 300.0, 0.1),
                                                    (3000.0, 35.0, 300.0, 10.0), (300.0, 10.0, 300.0, 1.0)):
        cfg = dataclasses.replace(MPCConfig(), weights=dataclasses.replace(
            MPCConfig().weights, k_tair=k_tair, k_w=k_w, k_dfan=2000.0, k_dsetpoint=700.0,
            setpoint_move_weight_reference_k_tair=reference))
        ctl = controller("full-setpoint", config=cfg)
        lay, b = ctl.layout, ctl.builder
        first_move_row = 4 * lay.prediction_steps + len(lay.inputs) * lay.prediction_steps
        for j in range(lay.control_steps):
            assert b.weights[first_move_row + lay.move_index(j, SETPOINT)] == pytest.approx(700.0 * setpoint_factor, rel=1e-12)
            assert b.weights[first_move_row + lay.move_index(j, 1)] == pytest.approx(2000.0 * k_w / 10.0, rel=1e-12)


@pytest.mark.parametrize("energy_cost", ["quadratic", "linear"])
def test_compiled_qp_assembly_equals_the_cost_term_by_term(energy_cost):
    """The compiled P, q, constant and pressure rows (mpc/kernels.py) against the cost of
    eq. (13) and the soft bounds (31) written out term by term on the predicted trajectory,
    with the magnitude and pressure-deviation terms switched on so every row kind is used."""
    from mpc.qp import predict
    rng = np.random.default_rng(11)
    cfg = dataclasses.replace(PAPER_MODEL, weights=dataclasses.replace(
        PAPER_MODEL.weights, k_pc=3.0, k_pe=2.0, k_fan=1.5, k_ags=0.5, k_pic=0.7, energy_cost=energy_cost))
    ctl = controller("full", config=cfg)
    w, sc, cons, lay = cfg.weights, cfg.scaling, cfg.constraints, ctl.layout
    stage = cfg.horizon.reference_horizon_steps / lay.prediction_steps
    for _ in range(4):
        ctl.last_applied = np.array([1.0, rng.uniform(0, 1), rng.uniform(0, 1)])
        m = random_measurements(rng)
        qp, u_op = ctl.build(m)
        x0 = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
        lin = ctl.model.evaluate(x0, u_op, m.theta)
        X, Y = predict(*discretize(lin, 1.0, "euler"), lin, lay, ctl.moves)
        Y[:, :, -1] += np.array([m.evaporator_air_out_k, m.total_power_w]) - lin.g   # output bias
        z = rng.uniform(-0.3, 0.3, lay.n_z)
        z[lay.n_moves:] = rng.uniform(0, 0.2, 4)
        zc = np.append(z, 1.0)
        cost = 0.0
        for i in range(lay.prediction_steps):
            t_air, power = Y[i] @ zc
            dp_c, dp_e = X[i, :2] @ zc
            cost += stage * w.k_tair * ((t_air - ctl.reference_k) / sc.temperature_scale_k) ** 2
            cost += stage * w.k_w * (power / sc.power_scale_w if energy_cost == "linear"
                                     else (power / sc.power_scale_w) ** 2)
            cost += stage * (w.k_pc * (dp_c / sc.pressure_scale_kpa) ** 2 + w.k_pe * (dp_e / sc.pressure_scale_kpa) ** 2)
            u_prev = u_op[:3] + ctl.moves[i, :3] @ z
            cost += stage * (w.k_pic * u_prev[0] ** 2 + w.k_fan * u_prev[1] ** 2 + w.k_ags * u_prev[2] ** 2)
        rate = {0: w.k_dpic, 1: w.k_dfan, 2: w.k_dags}
        for j in range(lay.control_steps):
            for k in lay.inputs:
                cost += rate[k] * z[lay.move_index(j, k)] ** 2
        slack = z[lay.n_moves:]
        cost += cons.slack_weight_quadratic * float(slack @ slack) + cons.slack_weight_linear * float(slack.sum())
        assert objective(qp, z) == pytest.approx(cost, rel=1e-10)
        az = qp.A @ z
        for c, i in enumerate(lay.pressure_steps):
            for which, (low, high) in enumerate(lay.slack):
                p_mpa = (X[i, which] @ zc + x0[which]) / sc.pressure_scale_kpa
                bound_lo = (cons.condenser_pressure_min_kpa, cons.evaporator_pressure_min_kpa)[which]
                bound_hi = (cons.condenser_pressure_max_kpa, cons.evaporator_pressure_max_kpa)[which]
                r, r_high = lay.pressure_row(c, which), lay.pressure_row(c, which, 1)
                assert az[r] - qp.l[r] == pytest.approx(p_mpa + z[low] - bound_lo / sc.pressure_scale_kpa,
                                                        rel=1e-10, abs=1e-12)
                assert qp.u[r_high] - az[r_high] == pytest.approx(bound_hi / sc.pressure_scale_kpa - p_mpa + z[high],
                                                                  rel=1e-10, abs=1e-12)
                assert qp.u[r] == np.inf and qp.l[r_high] == -np.inf


def baseline_measurements_and_controller(scenario):
    """Measurements of the first 120 s of an SC03 baseline run on `external`, and a default
    SLMPC of ``scenario`` to build QPs at them."""
    from plant.baseline import BaselineController
    from plant.vehicle import VehiclePlant
    from study.config import ResolvedConfig
    from study.analyses.prediction_errors import Recorder
    from study.loop.closed_loop import closed_loop
    cfg = ResolvedConfig()
    plant = cfg.plants["external"]
    recorder = Recorder(BaselineController(plant.baseline))
    closed_loop(VehiclePlant(plant), recorder, cfg.cycle, 120)
    ctl = SLMPCController(cfg.mpc_for("external"), scenario=scenario, clutch="relaxed", reference_c=4.0,
                          refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline)
    return recorder.measurements, ctl


@pytest.mark.parametrize("scenario", ["full", "full-setpoint"])
def test_the_one_call_structured_step_equals_estimate_linearize_then_build(scenario):
    """QPBuilder.build_measured (the linear prediction's step: state estimate, Jacobians, bias
    and QP in one compiled call) gives, bit for bit, the QP and state of the staged path:
    rollout_start's estimate, the model's evaluate, the output bias, discretize() and build()."""
    measurements, ctl = baseline_measurements_and_controller(scenario)
    rng = np.random.default_rng(5)
    for m in measurements[::10]:
        u_op = np.array([float(rng.integers(0, 2)), rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1)])
        integrator = rng.uniform(0.05, 1.0)
        assert_one_call_step_is_the_staged_one(ctl, m, integrator, u_op)


@pytest.mark.parametrize("scenario, clutch_rollout", [("clutch-only", True), ("full", True),
                                                     ("full-setpoint", True), ("full", False)])
def test_the_one_call_rollout_step_equals_estimate_roll_out_then_build(scenario, clutch_rollout):
    """QPBuilder.build_rollout (the default step: the state estimate, the model, the free and the
    switched-clutch rollouts and the QP in one compiled call) gives, bit for bit, the QP and state
    of the staged path; and a rollout's f and g without the Jacobians are the model's own."""
    from mpc.structured import evaluate
    measurements, ctl = baseline_measurements_and_controller(scenario)
    rng = np.random.default_rng(6)
    for m in measurements[::15]:
        u_op = np.array([float(rng.integers(0, 2)), rng.uniform(0, 1), rng.uniform(0, 1), rng.uniform(0, 1)])
        integrator = rng.uniform(0.05, 1.0)
        assert_rollout_step_is_the_staged_one(ctl, m, integrator, u_op, clutch_rollout)
        x, mu = ctl.model.estimate(m, integrator, u_op[3])
        args = (ctl.model.parameters, ctl.model.fit_table, x, u_op, np.asarray(m.theta, dtype=float), mu,
                m.evaporator_pressure_kpa)
        full, bare = evaluate(*args), evaluate(*args, False)
        np.testing.assert_array_equal(full[0], bare[0])
        np.testing.assert_array_equal(full[1], bare[1])


def test_daqp_refusals_are_failed_solves_and_the_next_qp_solves():
    """Data DAQP refuses is a failed solve the controller can hold through, never an exception
    or a wrong answer: an indefinite first P (setup refused, set up again on the next QP) and
    crossing bounds (update refused)."""
    from mpc.qp import QPData
    from mpc.solver import DAQPAdapter
    layout = PAPER_MODEL.horizon.layout((0,))
    n, rows = layout.n_z, layout.n_rows
    rng = np.random.default_rng(3)
    a = rng.normal(size=(rows, n))
    good = QPData(np.eye(n) * 2.0, -np.ones(n), a, np.full(rows, -10.0), np.full(rows, 10.0), 0.0)
    indefinite = QPData(-np.eye(n), good.q, a, good.l, good.u, 0.0)
    crossing = QPData(good.P, good.q, a, good.l, np.full(rows, -20.0), 0.0)
    solver = DAQPAdapter(layout, DAQP)
    solver.load(indefinite)
    refused = solver.solve()
    assert not refused.ok and "-" in refused.status
    for qp, ok in ((good, True), (crossing, False), (good, True)):
        solver.load(qp)
        solution = solver.solve()
        assert solution.ok == ok, qp
        if ok:   # P = 2I, q = -1: the unconstrained optimum z = 1/2, inside these bounds
            np.testing.assert_allclose(solution.z, 0.5, atol=1e-12)


def test_a_solution_with_a_nan_or_infinite_entry_is_not_finite():
    """The adapters' check of a solution (:func:`mpc.solver.finite`) fails a NaN or an infinite
    entry anywhere and passes any solution of bounded moves and slacks."""
    from mpc.solver import finite
    z = np.linspace(-1.0, 1.0, 22)
    assert finite(z) and finite(np.zeros(22)) and finite(z * 1e100)
    for bad in (np.nan, np.inf, -np.inf):
        for index in (0, 11, 21):
            broken = z.copy()
            broken[index] = bad
            assert not finite(broken), (bad, index)


def test_daqp_solutions_own_their_arrays():
    """The DAQP adapter hands out DAQP's returned arrays without copying them: each solve's z and
    duals must be its own (the exact clutch keeps the best pattern's solution across later
    solves), and changing one must not reach the next."""
    from mpc.qp import QPData
    from mpc.solver import DAQPAdapter
    layout = PAPER_MODEL.horizon.layout((0,))
    n, rows = layout.n_z, layout.n_rows
    a = np.random.default_rng(4).normal(size=(rows, n))
    solver = DAQPAdapter(layout, DAQP)
    solver.load(QPData(np.eye(n) * 2.0, -np.ones(n), a, np.full(rows, -10.0), np.full(rows, 10.0), 0.0))
    first = solver.solve()
    kept = first.z.copy()
    solver.update_bounds(np.full(rows, -10.0), np.full(rows, 9.0))
    second = solver.solve()
    assert first.ok and second.ok
    assert not np.shares_memory(first.z, second.z) and not np.shares_memory(first.dual, second.dual)
    second.z[:] = 7.0
    np.testing.assert_array_equal(first.z, kept)
    assert not np.shares_memory(solver.solve().z, second.z)


def test_daqp_bounds_refused_in_a_clutch_pattern_fail_that_pattern_only():
    """The exact clutch sets each pattern's bounds on one loaded QP: crossing bounds fail their
    pattern, the next pattern's good bounds solve; after a refused load (an indefinite P) no
    pattern solves until the next QP is loaded."""
    from mpc.qp import QPData
    from mpc.solver import DAQPAdapter
    layout = PAPER_MODEL.horizon.layout((0,))
    n, rows = layout.n_z, layout.n_rows
    a = np.random.default_rng(4).normal(size=(rows, n))
    good = QPData(np.eye(n) * 2.0, -np.ones(n), a, np.full(rows, -10.0), np.full(rows, 10.0), 0.0)
    solver = DAQPAdapter(layout, DAQP)
    solver.load(good)
    solver.update_bounds(good.l, np.full(rows, -20.0))
    assert not solver.solve().ok
    solver.update_bounds(good.l, good.u)
    solution = solver.solve()
    assert solution.ok
    np.testing.assert_allclose(solution.z, 0.5, atol=1e-12)
    solver.load(QPData(-np.eye(n), good.q, a, good.l, good.u, 0.0))
    solver.update_bounds(good.l, good.u)
    assert not solver.solve().ok
    solver.load(good)
    assert solver.solve().ok


@pytest.mark.parametrize("method", ["euler", "zoh"])
def test_the_one_call_paper_model_step_equals_linearize_then_build(method):
    """For eqs. (6)-(9) too, QPBuilder.build_measured (mpc.model.qp_step) gives bit for bit the
    QP of the staged path, with Euler (the paper's) and exact ZOH: the measured pressures as the
    state, the model's evaluate, the output bias, discretize() and build()."""
    cfg = dataclasses.replace(PAPER_MODEL, horizon=dataclasses.replace(PAPER_MODEL.horizon, discretization=method))
    ctl = controller("full", config=cfg)
    rng = np.random.default_rng(8)
    for _ in range(4):
        m = random_measurements(rng)
        u_op = np.array([float(rng.integers(0, 2)), rng.uniform(0, 1), rng.uniform(0, 1), 0.0])
        assert_one_call_step_is_the_staged_one(ctl, m, None, u_op)


@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_a_prediction_spanning_more_than_the_pressure_band_is_still_feasible(backend):
    """Each soft pressure bound is a row of its own, so the shared slacks relax the lowest and
    the highest predicted pressure independently: a prediction whose condenser pressure falls
    below p_min at one step and rises above p_max at another (no feasible slack with one
    two-sided row per step) solves, and the slacks are exactly the two violations."""
    cfg = from_mapping(MPCConfig, {"solver": {"backend": backend}})
    ctl = controller("full", config=cfg)
    lay, builder = ctl.layout, ctl.builder
    n_p, nz = lay.prediction_steps, lay.n_z
    cons = cfg.constraints
    X = np.zeros((n_p, 2, nz + 1))
    Y = np.zeros((n_p, 2, nz + 1))
    x_op = np.array([1200.0, 300.0])
    X[:, 0, nz] = np.linspace(cons.condenser_pressure_min_kpa - 150.0, cons.condenser_pressure_max_kpa + 250.0, n_p) - x_op[0]
    Y[:, 0, nz] = 278.15
    Y[:, 1, nz] = 2000.0
    qp = builder.build_from_prediction(X, Y, x_op, np.array([1.0, 0.5, 0.5, 0.0]), 277.15)
    ctl.solver.load(qp)
    solution = ctl.solver.solve()
    assert solution.ok, solution.status
    z = solution.z
    (low, high), _ = lay.slack
    checked = [i for i in lay.pressure_steps]
    pressures = X[checked, 0, nz] + x_op[0]
    assert z[low] * cfg.scaling.pressure_scale_kpa == pytest.approx(cons.condenser_pressure_min_kpa - pressures.min(), rel=1e-6)
    assert z[high] * cfg.scaling.pressure_scale_kpa == pytest.approx(pressures.max() - cons.condenser_pressure_max_kpa, rel=1e-6)


def test_pattern_clutch_takes_the_cheapest_rollout_priced_pattern_and_keeps_its_dwell():
    """clutch = "patterns": each step the clutch is the first level of the cheapest pattern by
    nonlinear rollout under the QP's cost (the first of equals: holding wins ties), and no change
    follows the last within clutch_patterns.dwell_s."""
    from mpc.rollout import rollout, rollout_start
    from plant.vehicle import VehiclePlant
    from study.config import ResolvedConfig
    cfg = ResolvedConfig()
    mpc = from_mapping(MPCConfig, {"weights": {"k_w": 70.0, "k_dpic": 100.0}}, base=cfg.mpc_for())
    ctl = SLMPCController(mpc, scenario="full", clutch="patterns", reference_c=4.0, refrigerant="R134a",
                          baseline_logic=BaselineLogic())
    plant = VehiclePlant(cfg.plant)
    plant.reset()
    ctl.reset()
    speeds = sc03().per_second(300)
    applied, checked = [], 0
    for k in range(300):
        m = plant.measure(speeds[k])
        previous = ctl.operating_point(m).copy()
        integrator = ctl.displacement.integrator
        since = ctl._patterns.since_change
        commands, status = ctl.step(m)
        applied.append(commands.clutch_command)
        if k % 25 == 0:   # the decision against the candidates priced here, independently
            p = ctl._patterns
            p.since_change = since
            start = rollout_start(ctl.model, m, integrator, previous, mpc.horizon.output_bias_correction)
            u = ctl.last_applied.copy()
            costs = []
            for levels, changes in p.candidates(int(round(previous[0]))):
                cmds = np.tile(u, (mpc.horizon.prediction_steps, 1))
                cmds[:, 0] = levels
                costs.append((p.cost(rollout(start, cmds, 1.0)[1], changes), levels[0]))
            best = min(costs, key=lambda c: c[0])
            assert commands.clutch_command == int(best[1]) or costs[0][0] == best[0]
            p.since_change = 0 if commands.clutch_command != int(round(previous[0])) else since + 1
            checked += 1
        plant.advance(commands, speeds[k])
    changes = np.flatnonzero(np.diff(applied)) + 1
    assert len(changes) >= 2 and checked >= 10
    assert np.all(np.diff(changes) >= mpc.clutch_patterns.dwell_s)


def test_sum_up_rounding_applies_the_relaxed_clutchs_on_time_within_half_a_step():
    """Sum-up rounding (solver.clutch_rounding = 'sum-up', the default): after every step the applied clutch's
    on-time differs from the relaxed clutch's by less than half a step (the carry's bound), where
    rounding each step at 0.5 loses the relaxed clutch's partial on-time (here it never declutches
    although the relaxed clutch lies below 1 in most steps)."""
    weights = {"k_tair": 19.6, "k_w": 7.66, "k_dpic": 2.83}   # a study sample in the flat middle
    paper = run_mpc("clutch-only", mpc_overrides={"solver": {"clutch_rounding": "threshold"}},
                    weights=weights, seconds=200).to_frame()
    summed = run_mpc("clutch-only", weights=weights, seconds=200).to_frame()   # the default
    assert (paper.relaxed_clutch < 0.95).mean() > 0.3 and (paper.clutch_command == 1.0).all()
    assert summed.qp_failed.sum() == 0
    deficit = np.cumsum(summed.relaxed_clutch.to_numpy() - summed.clutch_command.to_numpy())
    assert np.all(deficit >= -0.5) and np.all(deficit < 0.5)
    assert summed.clutch_command.diff().abs().sum() > 10   # the partial on-time is applied


def test_the_report_says_how_the_clutch_was_rounded():
    from pathlib import Path
    from study.config import load_config
    from study.report.html import clutch_text
    assert clutch_text(load_config(None)) == "the relaxed QP's clutch rounded with memory (sum-up rounding)"
    folder = Path(__file__).resolve().parents[1] / "configs" / "paper"
    assert clutch_text(load_config(folder)) == "the relaxed QP's clutch rounded at 0.5 each step (the paper's)"
