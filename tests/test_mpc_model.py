"""The prediction model: its property fits and its analytic Jacobians (eq. 10)."""

import numpy as np
import pytest

from mpc.fits import saturation_data
from mpc.model import PredictionModel
from mpc.parameters import MPCConfig
from study.analyses.mismatch import mismatch_summary, one_step_mismatch
from plant.drive_cycle import sc03


@pytest.fixture(scope="module")
def model():
    return PredictionModel(MPCConfig(), "R134a")


def random_points(n, seed=3):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        x = np.array([rng.uniform(800, 2800), rng.uniform(150, 900)])
        u = np.array([rng.uniform(0, 1), rng.uniform(0.05, 1), rng.uniform(0, 1), rng.uniform(0, 1)])
        theta = np.array([rng.uniform(0.005, 0.08), rng.uniform(0.05, 0.15), rng.uniform(300, 320),
                          rng.uniform(290, 320), rng.uniform(4.1e5, 4.6e5), rng.uniform(0.5, 30),
                          rng.uniform(3.95e5, 4.2e5)])
        p_meas = x[1] * rng.uniform(0.9, 1.1)
        yield x, u, theta, p_meas


def central_difference(fun, z, step):
    cols = []
    for i in range(len(z)):
        dz = np.zeros_like(z)
        dz[i] = step[i]
        cols.append((fun(z + dz) - fun(z - dz)) / (2 * step[i]))
    return np.array(cols).T


def assert_close(analytic, numeric):
    scale = np.max(np.abs(numeric)) + 1e-300
    for a, n in zip(analytic.ravel(), numeric.ravel()):
        if abs(n) > 1e-6 * scale:  # entries that are not ~0
            assert a == pytest.approx(n, rel=1e-5)
        else:
            assert abs(a) <= 1e-5 * scale


def test_jacobians_match_central_differences(model):
    for x, u, theta, p_meas in random_points(25):
        lin = model.evaluate(x, u, theta, p_meas)
        hx = np.array([1e-3, 1e-3])
        hu = np.full(4, 1e-6)
        assert_close(lin.A, central_difference(lambda z: model.dynamics(z, u, theta, p_meas), x, hx))
        assert_close(lin.B, central_difference(lambda z: model.dynamics(x, z, theta, p_meas), u, hu))
        assert_close(lin.C, central_difference(lambda z: model.outputs(z, u, theta, p_meas), x, hx))
        assert_close(lin.D, central_difference(lambda z: model.outputs(x, z, theta, p_meas), u, hu))


def test_property_fits_against_coolprop(model):
    pc = np.geomspace(700, 3000, 37)
    pe = np.geomspace(100, 1300, 37)
    dc, de = saturation_data("R134a", pc), saturation_data("R134a", pe)
    f = model.fits
    assert max(abs(f.condenser_saturation_k.value_and_slope(p)[0] - t) for p, t in zip(pc, dc["t"])) < 0.05
    assert max(abs(f.evaporator_saturation_k.value_and_slope(p)[0] - t) for p, t in zip(pe, de["t"])) < 0.05
    assert max(abs(f.condenser_liquid_enthalpy.value_and_slope(p)[0] - h) for p, h in zip(pc, dc["h_l"])) < 600
    assert max(abs(f.evaporator_vapour_density.value_and_slope(p)[0] / r - 1) for p, r in zip(pe, de["rho_g"])) < 0.01


def test_clutch_cools_and_costs_power(model):
    x, theta = np.array([1500.0, 300.0]), np.array([0.04, 0.11, 310, 300, 4.4e5, 10, 4.02e5])
    lin = model.evaluate(x, [1, 0.5, 1], theta)
    assert lin.B[1, 0] < 0 < lin.B[0, 0]      # engaging lowers p_e and raises p_c
    assert lin.D[1, 0] > 0                      # and costs power
    assert lin.B[0, 1] < 0 and lin.B[0, 2] < 0  # fan and AGS lower p_c


def test_one_step_mismatch_against_the_plant_is_bounded_and_reported(default_config):
    summary = mismatch_summary(one_step_mismatch(default_config, model="paper"))
    print("one-step mismatch:", summary)
    # The model drifts, but by no more than a few typical 1-s pressure steps.
    assert summary["condenser_pressure_rms_kpa"] < 5 * summary["condenser_pressure_mean_step_kpa"]
    assert summary["evaporator_pressure_rms_kpa"] < 5 * summary["evaporator_pressure_mean_step_kpa"]
    assert abs(summary["air_out_bias_k"]) < 10.0


@pytest.mark.parametrize("regulated", ["outlet_air", "suction_pressure"])
def test_structured_model_jacobians_match_central_differences(regulated):
    import dataclasses
    from mpc.structured_model import StructuredModel
    cfg = MPCConfig()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, structure="plant",
                                                             displacement_regulated=regulated))
    model = StructuredModel(cfg, "R134a", 277.15)
    rng = np.random.default_rng(8)
    checked = 0
    for x2, u, theta, p_meas in random_points(40, seed=5):
        wall = rng.uniform(275, 290)
        # Keep the displacement law strictly inside its bounds so it is differentiable.
        e, _ = model.control_error(np.array([x2[0], x2[1], wall, wall + 0.5, 0.0]), u[3])
        kp, _ = model.gain()
        integ = rng.uniform(0.1, 0.9) - kp * e
        x = np.array([x2[0], x2[1], wall, wall + 0.5, integ])
        mu = rng.uniform(0.02, 0.1)
        lin = model.evaluate(x, u, theta, mu, p_meas)
        raw = kp * e + integ
        if not 0.1 < raw < 0.95:
            continue
        checked += 1
        hx = np.array([1e-3, 1e-3, 1e-4, 1e-4, 1e-6])
        hu = np.full(4, 1e-6)
        assert_close(lin.A, central_difference(lambda z: model.evaluate(z, u, theta, mu, p_meas).f, x, hx))
        assert_close(lin.B, central_difference(lambda z: model.evaluate(x, z, theta, mu, p_meas).f, u, hu))
        assert_close(lin.C, central_difference(lambda z: model.evaluate(z, u, theta, mu, p_meas).g, x, hx))
        assert_close(lin.D, central_difference(lambda z: model.evaluate(x, z, theta, mu, p_meas).g, u, hu))
    assert checked >= 10


@pytest.mark.parametrize("regulated", ["outlet_air", "suction_pressure"])
def test_the_compiled_rollout_is_the_interpreted_loop_over_evaluate_bit_for_bit(regulated):
    """The rollout takes what depends on inputs and theta alone once per command and no array
    per sub-step (mpc.structured.held_terms, state_terms): the same f and g as evaluate's, to
    the bit, over commands that switch the clutch and move fan, AGS and set-point."""
    import dataclasses
    from mpc.rollout import RolloutStart, rollout
    from mpc.structured_model import StructuredModel
    cfg = MPCConfig()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, structure="plant",
                                                             displacement_regulated=regulated))
    model = StructuredModel(cfg, "R134a", 277.15)
    rng = np.random.default_rng(21)
    for x2, u, theta, p_meas in random_points(12, seed=9):
        wall = rng.uniform(275, 290)
        x0 = np.array([x2[0], x2[1], wall, wall + rng.uniform(-1, 1), rng.uniform(0, 1)])
        mu = rng.uniform(0.02, 0.1)
        commands = np.tile(u, (30, 1))
        commands[10:, 0] = 1.0 - np.round(u[0])
        commands[20:, 1:] = rng.uniform(0, 1, size=3)
        compiled = (model.parameters, model.fit_table, theta, mu, p_meas)
        start = RolloutStart(x0, lambda x, v: model.evaluate(x, v, theta, mu, p_meas), rng.normal(size=2), compiled)
        for columns in (4, 3):   # full-setpoint's four inputs, full control's three
            assert [a.shape for a in rollout(start, commands[:0, :columns], 1.0)] == [(0, 5), (0, 2)]
            fast = rollout(start, commands[:, :columns], 1.0)
            interpreted = rollout(dataclasses.replace(start, compiled=None), commands[:, :columns], 1.0)
            np.testing.assert_array_equal(fast[0], interpreted[0])
            np.testing.assert_array_equal(fast[1], interpreted[1])


#: evaluate's f, g, A[p_e, p_e] and D[W, clutch] at one state, as f27aaa1's evaluate gave them
#: (before it was split into held_terms, engaged_flow, state_terms and total_power_w).
PINNED_EVALUATE = {
    "outlet_air": (["-0x1.99e9f8e6638c1p+4", "0x1.63152b58cffa5p+8", "-0x1.b02c1b4976c4dp+2", "0x1.a02b71effaf00p+1",
                    "-0x1.16872b020c417p-6"], ["0x1.1700000000000p+8", "0x1.3708c018dbe52p+10"],
                   "-0x1.c079009b61e3fp+1", "0x1.1770b775247e0p+10"),
    "suction_pressure": (["-0x1.51c96c70e797ep+5", "0x1.88ece8409df87p+8", "-0x1.b02c1b4976c4dp+2",
                          "0x1.a02b71effaf00p+1", "0x0.0p+0"], ["0x1.1700000000000p+8", "0x1.2a1dce940a12bp+9"],
                         "-0x1.a60108a26a58ep+1", "0x1.d5db7a993688cp+8"),
}


@pytest.mark.parametrize("regulated", sorted(PINNED_EVALUATE))
def test_the_structured_model_evaluates_as_before_its_split(regulated):
    """A refactor of the compiled equations keeps their values: to 1e-12 relative. The same
    operations give the same bits on one machine, but the pinned values came from another CPU:
    on an AMD EPYC, f[p_c] (a difference of two near-equal heat flows over the capacitance)
    differs from them by 2.1e-14 relative, a few units in the last place of its terms (numba
    compiles for the CPU it runs on, libm differs). A changed equation moves them far more."""
    import dataclasses
    from mpc import structured
    from mpc.structured_model import StructuredModel
    cfg = MPCConfig()
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, structure="plant",
                                                             displacement_regulated=regulated))
    model = StructuredModel(cfg, "R134a", 277.15)
    x = np.array([1500.0, 280.0, 281.5, 279.0, 0.4])
    u = np.array([1.0, 0.6, 0.5, 0.3])
    theta = np.array([0.03, 0.1, 308.0, 300.0, 4.3e5, 12.0, 4.05e5])
    f, g, a, _b, _c, d, _e, _f = structured.evaluate(model.parameters, model.fit_table, x, u, theta, 0.05, 285.0)
    f_pinned, g_pinned, a_pe, d_w = PINNED_EVALUATE[regulated]
    got = [*f, *g, a[1, 1], d[1, 0]]
    expected = [float.fromhex(v) for v in [*f_pinned, *g_pinned, a_pe, d_w]]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0.0)


def test_speed_partials_match_central_differences(model):
    import dataclasses
    from mpc.structured_model import StructuredModel
    structured = StructuredModel(dataclasses.replace(MPCConfig(), model=dataclasses.replace(
        MPCConfig().model, structure="plant")), "R134a", 277.15)
    for x, u, theta, p_meas in random_points(10, seed=12):
        h = 1e-4
        up, down = theta.copy(), theta.copy()
        up[5] += h
        down[5] -= h
        lin = model.evaluate(x, u, theta, p_meas)
        np.testing.assert_allclose(lin.E, (model.dynamics(x, u, up, p_meas) - model.dynamics(x, u, down, p_meas)) / (2 * h), rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(lin.F, (model.outputs(x, u, up, p_meas) - model.outputs(x, u, down, p_meas)) / (2 * h), rtol=1e-5, atol=1e-7)
        xs = np.array([x[0], x[1], 280.0, 280.5, 0.4])
        ls = structured.evaluate(xs, u, theta, 0.05, p_meas)
        fd = (structured.evaluate(xs, u, up, 0.05, p_meas).f - structured.evaluate(xs, u, down, 0.05, p_meas).f) / (2 * h)
        np.testing.assert_allclose(ls.E, fd, rtol=1e-5, atol=1e-9)
