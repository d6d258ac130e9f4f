"""Identification: excitation data, simulation-error fit, shipped per-preset models, loading."""

import dataclasses
import math
import tomllib

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mpc.controller import SLMPCController
from mpc.qp import discretize, predict
from mpc.rollout import rollout, rollout_start
from plant.configuration import ConfigError
from study.cli import app
from study.config import SHIPPED_IDENTIFIED, load_config
from study.analyses.identify import FREE_PARAMETERS, excite, fit, identify, model_toml, structured_config, with_model
from study.analyses.prediction_errors import REPORT_HORIZONS, build_model, predictions
from study.loop.build import run_one
from study.loop.closed_loop import metrics


@pytest.fixture(scope="module")
def udds():
    config = load_config(None, cycle="udds")
    return config, excite(config, "external")


def test_excitation_moves_every_actuator_and_is_seeded(udds):
    config, record = udds
    commands = record.commands
    assert set(np.unique(commands[:, 0])) == {0.0, 1.0}
    assert len(np.unique(commands[:, 1])) >= 4 and len(np.unique(commands[:, 2])) == 3
    again = excite(config, "external")
    assert np.array_equal(again.commands, commands) and np.array_equal(again.observed, record.observed)


@pytest.mark.fit
def test_identification_recovers_known_parameters_from_model_data(udds):
    """Data the model itself generated with known parameters: the fit from nominal finds them."""
    config, record = udds
    plant = config.plants["external"]
    nominal = structured_config(config.mpc, plant)
    truth = {k: getattr(nominal.model, k) * r for k, r in zip(FREE_PARAMETERS, (1.3, 0.8, 1.2, 0.75, 1.1, 1.25))}
    horizon = 30
    starts = np.arange(100, 100 + 8 * horizon, horizon)   # disjoint windows: one consistent record
    synthetic = dataclasses.replace(record)
    synthetic.observed = record.observed.copy()
    generated = predictions(with_model(nominal, truth), plant, record, starts, horizon)
    for k, window in zip(starts, generated):
        synthetic.observed[k + 1:k + 1 + horizon, :] = window
    values, result, _bounds, cost_nominal = fit(nominal, plant, synthetic, starts, horizon, max_evaluations=40)
    assert cost_nominal > 1.0 and result.cost < 1e-6 * cost_nominal
    for name in FREE_PARAMETERS:
        assert values[name] == pytest.approx(truth[name], rel=2e-3), name


def test_rollout_matches_a_finer_integration(udds):
    """The 0.2-s Euler sub-step is converged: within 0.1 K and 100 W (the fast transient just after a command step) of a 0.02-s one over 30 s."""
    config, record = udds
    plant = config.plants["external"]
    mpc = structured_config(config.mpc, plant)
    model = build_model(mpc, plant)
    start = rollout_start(model, record.measurements[300], 0.3, record.commands[299], True)
    _, coarse = rollout(start, record.commands[300:330], 1.0)
    _, fine = rollout(start, record.commands[300:330], 1.0, substep_s=0.02)
    assert np.max(np.abs(coarse[:, 0] - fine[:, 0])) < 0.1
    assert np.max(np.abs(coarse[:, 1] - fine[:, 1])) < 100.0


def shipped_errors(preset):
    return pd.read_csv(SHIPPED_IDENTIFIED / f"{preset}-errors.csv").set_index(["predictor", "steps"])


@pytest.mark.parametrize("preset", ["external", "mechanical", "paper-baseline"])
def test_shipped_models_beat_persistence_and_the_paper_model(preset):
    """Outlet air: well below persistence and the paper model at 10 and 30 steps. Power: below
    persistence, and at least level with the paper model (within 1 %): since the compressor's
    drag is the data sheet's speed map instead of a fitted constant (which priced declutching 3.3
    times too low), the mechanical preset's 10-step power error is 747 W against the paper
    model's 744 W."""
    e = shipped_errors(preset)
    assert sorted(e.index.get_level_values("steps").unique()) == list(REPORT_HORIZONS)
    for column, paper_share in (("t_eao_rms_k", 1.0), ("power_rms_w", 1.01)):
        for steps in (10, 30):
            after = e.loc[("identified", steps), column]
            assert after <= 0.7 * e.loc[("persistence", steps), column], (column, steps)
            assert after < paper_share * e.loc[("paper", steps), column], (column, steps)


def test_paper_baseline_identifies_as_mechanical():
    """Same compressor and valve; only the baseline's fan/AGS rule differs, which excitation overrides."""
    a = tomllib.loads((SHIPPED_IDENTIFIED / "mechanical.toml").read_text())["model"]
    b = tomllib.loads((SHIPPED_IDENTIFIED / "paper-baseline.toml").read_text())["model"]
    assert a == b


@pytest.mark.fit
def test_shipped_external_model_is_what_identify_writes():
    """Regenerate the shipped default: equal to the file to 1e-3. The least-squares fit stops at
    its tolerance, and the path it takes there depends on the CPU's floating point (numba's
    compiled kernels, libm): on one machine a refit is the file to the bit, on another (an AMD
    EPYC against the machine that wrote it) it differs by up to 2.2e-4 relative
    (evaporator_air_ua_w_per_k)."""
    config = load_config(None, cycle="udds")
    result = identify(config, "external")
    shipped = tomllib.loads((SHIPPED_IDENTIFIED / "external.toml").read_text())["model"]
    fresh = tomllib.loads(model_toml(result, "test"))["model"]
    assert shipped.keys() == fresh.keys()
    for key, value in shipped.items():
        if isinstance(value, str):
            assert fresh[key] == value
        else:
            assert fresh[key] == pytest.approx(value, rel=1e-3), key


@pytest.mark.fit
def test_identify_command_writes_a_model_the_mpc_loads(tmp_path):
    out = tmp_path / "cfg" / "identified"
    result = CliRunner().invoke(app, ["identify", "--evaluations", "1", "--output", str(out)])
    assert result.exit_code == 0, result.output
    assert "below persistence" in result.output and "held-out windows" in result.output
    assert ("the QP's prediction (horizon.free_response = 'nonlinear', clutch_response = 'rollout', move_response = "
            "'linear': 'identified, nonlinear free response + clutch rollout') against persistence" in result.output)
    assert "following the compressor map: t_eao_rms_k" in result.output
    assert "engaged compressor's drag over the" in result.output
    (tmp_path / "cfg" / "mpc.toml").write_text('[horizon]\ndiscretization = "zoh"\n[model]\nidentified = true\n')
    config = load_config(tmp_path / "cfg")
    own = tomllib.loads((out / "external.toml").read_text())["model"]
    mpc = config.mpc_for("external")
    assert mpc.model.structure == "plant"
    assert mpc.model.condenser_air_ua_w_per_k == pytest.approx(own["condenser_air_ua_w_per_k"])
    assert config.hash() != load_config(None).hash()


def test_identified_models_load_per_preset_and_enter_the_hash(tmp_path):
    (tmp_path / "mpc.toml").write_text('[horizon]\ndiscretization = "zoh"\n[model]\nidentified = true\n')
    (tmp_path / "study.toml").write_text('presets = ["external", "mechanical"]\n')
    config = load_config(tmp_path)
    assert config.mpc_for("external").model.displacement_regulated == "outlet_air"
    assert config.mpc_for("mechanical").model.displacement_regulated == "suction_pressure"
    shipped = tomllib.loads((SHIPPED_IDENTIFIED / "mechanical.toml").read_text())["model"]
    assert config.mpc_for("mechanical").model.condenser_air_ua_w_per_k == shipped["condenser_air_ua_w_per_k"]
    assert config.mpc.model.condenser_air_ua_w_per_k != shipped["condenser_air_ua_w_per_k"]  # nominal
    assert "identified_models" in config.as_dict()
    traj = run_one(dataclasses.replace(config, study=dataclasses.replace(config.study, presets=("mechanical",))),
                   "full", preset="mechanical")
    m = metrics(traj)
    assert math.isfinite(m["energy_total_kj"]) and m["rmse_settled_c"] < 5.0


def test_a_bad_identified_model_is_refused_naming_its_file(tmp_path):
    (tmp_path / "mpc.toml").write_text('[model]\nidentified = true\n')
    (tmp_path / "identified").mkdir()
    bad = tmp_path / "identified" / "external.toml"
    bad.write_text("[model]\ncompressor_efficiency = 7.0\n")
    with pytest.raises(ConfigError, match=r"identified/external\.toml.*compressor_efficiency"):
        load_config(tmp_path)
    bad.write_text("[horizon]\nprediction_steps = 3\n")
    with pytest.raises(ConfigError, match="external.toml: expected only a \\[model\\] table"):
        load_config(tmp_path)


def test_a_free_response_replaces_only_the_constant_column(udds):
    """Given the linearization's own inputs-held prediction as the free response, the QP is the
    linear one exactly; the nonlinear rollout changes the constant and keeps the moves' terms."""
    config, record = udds
    plant = config.plants["external"]
    paper_model = dataclasses.replace(
        config.mpc, model=dataclasses.replace(config.mpc.model, structure="paper", identified=False),
        horizon=dataclasses.replace(config.mpc.horizon, discretization="euler", free_response="linear",
                                    clutch_response="linear"))
    ctl = SLMPCController(paper_model, scenario="full", clutch="relaxed", reference_c=4.0,
                          refrigerant=plant.refrigerant.fluid, baseline_logic=plant.baseline)
    m = record.measurements[300]
    ctl.build(record.measurements[299])
    qp_linear, u_op = ctl.build(m)
    x_op = np.array([m.condenser_pressure_kpa, m.evaporator_pressure_kpa])
    lin = ctl.model.evaluate(x_op, u_op, m.theta)
    a_d, b_d, drift = discretize(lin, 1.0, "euler")
    X, Y = predict(a_d, b_d, drift, lin, ctl.layout, ctl.moves)
    bias = np.array([m.evaporator_air_out_k - lin.g[0], m.total_power_w - lin.g[1]])
    nz = ctl.layout.n_z
    same = ctl.builder.build(lin, x_op, u_op, ctl.reference_k, a_d, b_d, drift, bias, None,
                             (X[:, :, nz] + x_op, Y[:, :, nz] + bias))
    for name in ("P", "q", "A", "l", "u"):
        assert np.allclose(getattr(same, name), getattr(qp_linear, name), rtol=1e-12, atol=1e-9), name
    start = rollout_start(ctl.model, m, None, u_op, True)
    states, outputs = rollout(start, np.tile(u_op, (ctl.layout.prediction_steps, 1)), 1.0)
    other = ctl.builder.build(lin, x_op, u_op, ctl.reference_k, a_d, b_d, drift, bias, None, (states, outputs))
    assert np.allclose(other.P, qp_linear.P) and not np.allclose(other.q, qp_linear.q)


def test_nonlinear_free_response_runs_closed_loop(tmp_path):
    (tmp_path / "mpc.toml").write_text('[horizon]\nfree_response = "nonlinear"\n')
    (tmp_path / "plant.toml").write_text("[simulation]\nrun_length_s = 90\n")
    m = metrics(run_one(load_config(tmp_path), "full"))
    assert m["rmse_settled_c"] < 3.0


def test_the_paper_structure_takes_no_identified_model_and_euler_needs_it(tmp_path):
    (tmp_path / "mpc.toml").write_text('[horizon]\ndiscretization = "euler"\n[model]\nstructure = "paper"\n')
    config = load_config(tmp_path)
    assert config.identified_models == {} and config.mpc_for("external").model.structure == "paper"
    (tmp_path / "mpc.toml").write_text('[horizon]\ndiscretization = "euler"\n')
    with pytest.raises(ConfigError, match=r"mpc\.toml: key 'horizon\.discretization' must be 'zoh'"):
        load_config(tmp_path)


def test_config_lists_the_identified_values_it_applies():
    result = CliRunner().invoke(app, ["config", "--section", "mpc", "--preset", "mechanical"])
    assert result.exit_code == 0
    shipped = tomllib.loads((SHIPPED_IDENTIFIED / "mechanical.toml").read_text())["model"]
    assert f"#   condenser_air_ua_w_per_k = {shipped['condenser_air_ua_w_per_k']!r}" in result.output
    tomllib.loads(result.output)  # still valid TOML


def test_a_study_of_full_setpoint_with_the_paper_model_is_refused_before_writing(tmp_path):
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    (cfg / "mpc.toml").write_text('[horizon]\ndiscretization = "euler"\n[model]\nstructure = "paper"\n')
    out = tmp_path / "study"
    for command in (["study"], ["sample"], ["run"]):
        result = CliRunner().invoke(app, command + ["--config", str(cfg), "--out", str(out)])
        assert result.exit_code == 2, result.output
        assert "scenario 'full-setpoint'" in result.output
        assert not out.exists()


def test_identify_says_how_long_a_cycle_it_needs(tmp_path):
    short = tmp_path / "short.csv"
    short.write_text("time_s,speed_mps\n0,0\n200,10\n")  # a training window per free parameter (5)
    result = CliRunner().invoke(app, ["identify", "--cycle", str(short), "--output", str(tmp_path / "o")])
    assert result.exit_code == 2 and "needs 219 s or more" in result.output
    assert not (tmp_path / "o").exists()


def test_the_oracle_refuses_a_rule_based_family():
    from study.config import ResolvedConfig
    from study.analyses.oracle import oracle_run
    with pytest.raises(ValueError, match="'thermostat' is not an SLMPC scenario"):
        oracle_run(ResolvedConfig(), "thermostat")


def test_the_setpoint_offset_gets_its_own_panel_only_when_it_moves(tmp_path):
    """full-setpoint's commanded offset is recorded, in [0, setpoint_offset_max_k], and plotted."""
    from study.report.figures import PANELS, SETPOINT_PANEL, timeseries_figure
    (tmp_path / "plant.toml").write_text("[simulation]\nrun_length_s = 120\n")
    config = load_config(tmp_path)
    moved = run_one(config, "full-setpoint").to_frame()
    held = run_one(config, "full").to_frame()
    offset = moved["setpoint_offset_command_k"]
    assert offset.max() > 0.5 and offset.min() >= 0.0
    assert offset.max() <= config.mpc.constraints.setpoint_offset_max_k + 1e-9
    assert (held["setpoint_offset_command_k"] == 0).all()
    titles = [a.text for a in timeseries_figure({"full-setpoint": moved}, 4.0, "t").layout.annotations]
    assert titles[-1] == SETPOINT_PANEL
    titles = [a.text for a in timeseries_figure({"full": held}, 4.0, "t").layout.annotations]
    assert titles == list(PANELS)


@pytest.mark.parametrize("preset", ["external", "mechanical"])
def test_the_structured_models_drag_of_an_engaged_compressor_is_the_plants_over_sc03(preset):
    """The engaged compressor's drag is the data sheet's speed map, not a fitted constant: over
    the SC03 baseline it gives the plant's drag energy within 10 % (measured: 0.8 % on external),
    across the plant's range of 193-475 W."""
    from study.analyses.prediction_errors import parasitic_match, recorded_run
    from study.loop.build import make_controller
    config = load_config(None, preset=preset)
    record = recorded_run(config, preset, make_controller(config, "baseline"))
    found = parasitic_match(structured_config(config.mpc_for(preset), config.plants[preset]), config.plants[preset], record)
    assert found["steps"] > 500
    assert abs(found["energy_error_pct"]) < 10.0, found
    assert found["plant_max_w"] > 1.5 * found["plant_min_w"]   # a speed map, not a constant, is needed


def test_a_diverging_rollout_costs_the_fit_more_than_any_finite_one(udds, monkeypatch):
    """A predicted step that is not finite where the record has a value counts DIVERGED_RESIDUAL
    (counted 0 before, a diverging parameter set fitted best: at 43 degC the scaled cost fell from
    2.1e5 to 115); steps past the record's end still count 0."""
    import study.analyses.identify as identify_module
    from study.analyses.identify import DIVERGED_RESIDUAL, residual_function
    config, record = udds
    plant_config = config.plants["external"]
    mpc = structured_config(config.mpc, plant_config)
    starts = np.array([100, len(record) - 5])   # the second window runs past the record's end
    residuals, _ = residual_function(mpc, plant_config, record, starts, 10)
    finite = residuals(np.zeros(len(FREE_PARAMETERS)))
    monkeypatch.setattr(identify_module, "predictions",
                        lambda *args: np.full((len(starts), 10, 4), np.nan))
    diverged = residuals(np.zeros(len(FREE_PARAMETERS)))
    past_end = finite == 0.0
    assert past_end.sum() >= 2 * 6 and np.all(diverged[past_end] == 0.0)
    assert np.all(diverged[~past_end] == DIVERGED_RESIDUAL)
    assert diverged @ diverged > finite @ finite


def test_a_record_holds_the_clutch_the_plant_applied_not_the_one_commanded(tmp_path):
    """At 43 degC ambient the excitation trips the high-pressure switch (27 times over UDDS); the
    model does not know the switch, so identification fits and scores it on the applied clutch.
    (On the commanded one the 43 degC fit's 1-step power error was 1420 W; on the applied 588 W.)"""
    from study.analyses.identify import Excitation, ExcitationController
    from study.analyses.prediction_errors import recorded_run
    (tmp_path / "plant.toml").write_text("[ambient]\ntemperature_c = 43.0\n")
    config = load_config(tmp_path, cycle="udds")
    record = recorded_run(config, "external", ExcitationController(Excitation()))
    commanded = ExcitationController(Excitation())
    commanded.reset()
    held = np.array([commanded.step(m)[0].clutch_command for m in record.measurements])
    assert np.all(np.isin(record.commands[:, 0], (0.0, 1.0)))
    assert np.sum((held == 1) & (record.commands[:, 0] == 0)) > 50   # the switch opened it
    assert np.all(record.commands[held == 0, 0] == 0)                # never engaged uncommanded


@pytest.mark.fit
def test_identify_fits_on_several_ambients_at_once(tmp_path):
    """--ambients excites at each ambient and fits on all the runs together (windows never span
    two runs); an ambient outside the plant's range is one line, exit 2."""
    from study.analyses.identify import joined
    out = tmp_path / "identified"
    result = CliRunner().invoke(app, ["identify", "--ambients", "25,43", "--evaluations", "1", "--output", str(out)])
    assert result.exit_code == 0, result.output
    text = (out / "external.toml").read_text()
    assert "--ambients 25,43" in text and "'UDDS at 25, 43 degC'" in text
    one = excite(load_config(None, cycle="udds"), "external")
    record, spans = joined([one, one])
    assert spans == [(0, len(one)), (len(one), len(one))] and len(record) == 2 * len(one)
    refused = CliRunner().invoke(app, ["identify", "--ambients", "25,99", "--output", str(tmp_path / "o")])
    assert refused.exit_code == 2 and "--ambients '99': out of range" in refused.output
    assert not (tmp_path / "o").exists()


def test_the_identified_map_follows_the_plants_compressor_speed(udds):
    """compressor_speed_map on the UDDS excitation: the speed the controller infers from its
    measurements (the flow per unit stroke over suction density and swept volume) lies within
    15 % of the plant's own compressor speed at each of the map's speeds, idle at standstill;
    and it is what the shipped model holds."""
    from plant.vehicle import VehiclePlant
    from study.analyses.identify import compressor_speed_map
    config, record = udds
    plant_config = config.plants["external"]
    shipped = tomllib.loads((SHIPPED_IDENTIFIED / "external.toml").read_text())["model"]
    mpc = with_model(structured_config(config.mpc, plant_config),
                     {k: v for k, v in shipped.items() if k in FREE_PARAMETERS})
    speeds, rpm = compressor_speed_map(mpc, plant_config, record, np.arange(60, int(0.6 * len(record))))
    assert speeds[0] < 0.5 and len(speeds) >= 8
    plant = VehiclePlant(plant_config)
    for v, n in zip(speeds, rpm):
        assert n == pytest.approx(plant.conditions(v).compressor_speed_rpm, rel=0.15), v
    np.testing.assert_allclose(speeds, shipped["compressor_speed_map_vehicle_speeds_mps"], rtol=1e-12)
    np.testing.assert_allclose(rpm, shipped["compressor_speed_map_rpm"], rtol=1e-6)


def test_identify_says_when_the_qps_prediction_is_not_in_its_table(tmp_path):
    """A formulation the error table has no row for (the moves along the rollout without the
    clutch's rollout) is said so, not reported under another predictor's name."""
    (tmp_path / "mpc.toml").write_text('[horizon]\nclutch_response = "linear"\nmove_response = "rollout"\n')
    result = CliRunner().invoke(app, ["identify", "--evaluations", "1", "--config", str(tmp_path),
                                      "--output", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert ("the QP's prediction (horizon.free_response = 'nonlinear', clutch_response = 'linear', move_response = "
            "'rollout') is not among the predictors above" in result.output)
    assert "against persistence:" not in result.output
