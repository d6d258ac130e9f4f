"""horizon.clutch_response = "rollout": the clutch moves' effect from a rollout with the clutch
switched, checked against the QP's own cost of the same commands priced from rollouts."""

import dataclasses

import numpy as np
import pytest

from mpc.clutch_patterns import ClutchPatterns
from mpc.controller import CLUTCH, SLMPCController
from mpc.parameters import MPCConfig
from mpc.qp import minimal_slack, objective
from mpc.rollout import rollout, rollout_start
from plant.configuration import ConfigError, from_mapping
from plant.drive_cycle import sc03
from plant.parameters import BaselineLogic
from plant.vehicle import VehiclePlant
from study.config import ResolvedConfig

ROLLOUT = {"horizon": {"free_response": "nonlinear", "clutch_response": "rollout"}}


def test_the_qp_prices_holding_and_switching_the_clutch_as_rollouts_of_those_commands_do():
    """At plant states along a run, the QP's cost of 'hold every input' and of 'switch the
    clutch now and hold it' equals the stage cost of the model's nonlinear rollout under those
    very commands (plus K_dpi_c for the switch): the prediction the QP optimises is the rollout."""
    cfg = ResolvedConfig()
    mpc = from_mapping(MPCConfig, ROLLOUT, base=cfg.mpc_for())
    ctl = SLMPCController(mpc, scenario="full", clutch="relaxed", reference_c=4.0, refrigerant="R134a",
                          baseline_logic=BaselineLogic())
    prices = ClutchPatterns(mpc, ctl.reference_k)
    plant = VehiclePlant(cfg.plant)
    plant.reset()
    ctl.reset()
    speeds = sc03().per_second(200)
    layout, checked = ctl.layout, 0
    for k in range(200):
        m = plant.measure(speeds[k])
        if k >= 40 and k % 40 == 0:
            integrator = ctl.displacement.integrator
            qp, u_op = ctl.build(m)
            start = rollout_start(ctl.model, m, integrator, u_op, True)
            held = np.tile(u_op, (layout.prediction_steps, 1))
            switched = held.copy()
            size = 1.0 - 2.0 * round(u_op[CLUTCH])
            switched[:, CLUTCH] += size
            for commands, changes in ((held, 0), (switched, 1)):
                z = np.zeros(layout.n_z)
                z[layout.move_index(0, CLUTCH)] = size * changes
                z = minimal_slack(qp, layout, z)
                assert not z[layout.n_moves:].any()   # the pressures stay in their bounds here
                expected = prices.cost(rollout(start, commands, 1.0)[1], changes)
                assert objective(qp, z) == pytest.approx(expected, rel=1e-9, abs=1e-9)
            checked += 1
        u, _ = ctl.step(m)
        plant.advance(u, speeds[k])
    assert checked == 4


def test_a_clutch_rollout_needs_the_nonlinear_free_response():
    with pytest.raises(ConfigError, match="horizon.clutch_response"):
        from_mapping(MPCConfig, {"horizon": {"free_response": "linear", "clutch_response": "rollout"}})


def test_a_rollout_that_leaves_the_physics_is_refined_until_it_stays_finite():
    """Engaging into a warm coil (mechanical, a full-setpoint sample at K_Tair 1.4, t = 312 s of
    SC03, its set-point move weight per K_W and the clutch rounded as when it was found) sends the 0.2-s Euler rollout
    non-finite within its first step; the rollout is taken again at 0.05 s, and the interpreted
    loop does the same."""
    import dataclasses
    from mpc.rollout import _NO_MOVES, REFINE_FACTOR, _euler_rollout
    from study.config import load_config
    from study.loop.build import make_controller, make_plant
    cfg = load_config(None, preset="mechanical")
    per_k_w = dataclasses.replace(cfg.mpc.weights, setpoint_move_weight_reference_k_tair=0.0)
    threshold = dataclasses.replace(cfg.mpc.solver, clutch_rounding="threshold")   # the loop it was found on
    cfg = dataclasses.replace(cfg, mpc=dataclasses.replace(cfg.mpc, weights=per_k_w, solver=threshold))
    weights = {"k_tair": 1.3977193310466536, "k_w": 12.674353788669032, "k_dpic": 2.788440286324721}
    ctl = make_controller(cfg, "full-setpoint", "relaxed", weights, "mechanical")
    plant = make_plant(cfg, "mechanical")
    speeds = cfg.cycle.per_second(313)
    plant.reset()
    ctl.reset()
    for k in range(312):
        u, _ = ctl.step(plant.measure(speeds[k]))
        plant.advance(u, speeds[k])
    m = plant.measure(speeds[312])
    u_op = ctl.operating_point(m)
    start = rollout_start(ctl.model, m, ctl.displacement.integrator, u_op, True)
    held = np.tile(u_op, (60, 1))
    coarse = _euler_rollout(*start.compiled, start.x0, held, start.output_bias, 1.0, 5, start.speeds, start.flow_scales,
                            _NO_MOVES, _NO_MOVES)
    assert not np.isfinite(coarse[0]).all()
    states, outputs = rollout(start, held, 1.0)
    assert np.isfinite(states).all() and np.isfinite(outputs).all()
    fine = _euler_rollout(*start.compiled, start.x0, held, start.output_bias, 1.0, 5 * REFINE_FACTOR,
                          start.speeds, start.flow_scales, _NO_MOVES, _NO_MOVES)
    np.testing.assert_array_equal(states, fine[0])
    interpreted = rollout(dataclasses.replace(start, compiled=None), held, 1.0)
    np.testing.assert_allclose(interpreted[0], states, rtol=1e-12)
    qp, _ = ctl.builder.build_rollout(ctl.model, np.array(m, dtype=float), ctl.displacement.integrator, u_op,
                                      ctl.reference_k, True, True)
    assert np.isfinite(qp.P).all() and np.isfinite(qp.q).all()
