"""Rule-based peers: each one's defining behaviour, and their validation."""

import numpy as np
import pytest

from plant.configuration import ConfigError
from plant.peers import SetpointSettings, ThermostatSettings
from study.config import ResolvedConfig
from study.loop.build import run_one, score


@pytest.fixture(scope="module")
def config():
    return ResolvedConfig()


def thermostat(config, **settings):
    traj = run_one(config, "thermostat", parameters=settings)
    return traj, score(config, traj)


def test_thermostat_respects_its_hysteresis(config):
    traj, m = thermostat(config, upper_band_k=1.0, lower_band_k=0.5)
    s = traj.signals
    sensed, command = s["evaporator_air_sensed_c"], s["clutch_command"]
    steps = np.diff(command)
    released = np.nonzero(steps < 0)[0] + 1   # the step whose measurement made it release
    engaged = np.nonzero(steps > 0)[0] + 1
    assert len(released) > 3 and len(engaged) > 3
    assert np.all(sensed[released] < 4.0 - 0.5)
    assert np.all(sensed[engaged] > 4.0 + 1.0)
    # Between a release and the next engage the sensed air never crossed the upper threshold.
    for r in released:
        later = engaged[engaged > r]
        end = later[0] if len(later) else len(sensed)
        assert np.all(sensed[r:end] <= 4.0 + 1.0)


def test_thermostat_cycles_less_as_its_band_widens(config):
    freq = [thermostat(config, upper_band_k=band, lower_band_k=0.0)[1]["clutch_changes_per_min"]
            for band in (0.5, 1.5, 3.0)]
    assert freq[0] > freq[1] > freq[2] > 0


def test_thermostat_minimum_times_are_held(config):
    traj, _ = thermostat(config, upper_band_k=0.25, lower_band_k=0.0, min_on_s=20, min_off_s=15)
    command = traj.signals["clutch_command"]
    changes = np.nonzero(np.diff(command))[0]
    lengths = np.diff(changes)            # steps each level was held between two changes
    levels = command[changes[:-1] + 1]    # the level of each of those stretches
    assert len(changes) > 4
    assert np.all(lengths[levels == 0] >= 15) and np.all(lengths[levels == 1] >= 20)
    assert lengths.min() < 25  # the minimum times bind, not a band that never switches


def test_setpoint_never_cycles(config):
    traj = run_one(config, "setpoint", parameters={"setpoint_offset_k": 3.0})
    m = score(config, traj)
    assert m["clutch_changes"] == 0 and np.all(traj.signals["clutch_command"] == 1)


@pytest.mark.parametrize("settings, fragment", [
    ({"upper_band_k": -1.0}, "upper_band_k = -1.0"),
    ({"lower_band_k": float("nan")}, "lower_band_k = nan"),
    ({"upper_band_k": 0.0, "lower_band_k": 0.0}, "must be > 0 K"),
    ({"min_on_s": 1e9}, "min_on_s"),
])
def test_bad_thermostat_settings_are_refused(settings, fragment):
    with pytest.raises(ValueError, match=fragment.replace("+", r"\+")):
        ThermostatSettings(**settings)


def test_bad_setpoint_and_unknown_parameters_are_refused(config):
    with pytest.raises(ValueError, match="setpoint_offset_k"):
        SetpointSettings(setpoint_offset_k=99.0)
    with pytest.raises(ConfigError, match="unknown parameter 'k_w'"):
        run_one(config, "thermostat", parameters={"k_w": 3.0})
    with pytest.raises(ConfigError, match="out of range"):
        run_one(config, "full", parameters={"k_w": 1e12})


def test_thermostat_band_follows_its_centre_offset(config):
    """centre_offset_k moves both thresholds: engage above T_ref + c + upper, release below
    T_ref + c - lower."""
    traj, _ = thermostat(config, upper_band_k=0.5, lower_band_k=0.5, centre_offset_k=2.0)
    s = traj.signals
    sensed, steps = s["evaporator_air_sensed_c"], np.diff(s["clutch_command"])
    released, engaged = np.nonzero(steps < 0)[0] + 1, np.nonzero(steps > 0)[0] + 1
    assert len(released) > 3 and len(engaged) > 3
    assert np.all(sensed[released] < 4.0 + 2.0 - 0.5) and np.all(sensed[released] > 4.0)
    assert np.all(sensed[engaged] > 4.0 + 2.0 + 0.5)


def test_thermostat_setpoint_cycles_on_a_shifted_setpoint(config):
    """The combined peer sends its set-point offset every step and cycles the clutch as the
    thermostat of the same band does."""
    traj = run_one(config, "thermostat-setpoint",
                   parameters={"upper_band_k": 0.5, "lower_band_k": 0.5, "centre_offset_k": 2.0,
                               "setpoint_offset_k": 2.0})
    s = traj.signals
    assert np.all(s["setpoint_offset_command_k"] == 2.0)
    assert score(config, traj)["clutch_changes"] > 6


def test_the_default_peer_runs_are_their_grid_then_draws_up_to_an_slmpc_scenarios_budget(tmp_path):
    """peers.sampling = "grid+lhs" (the default): each family with a grid runs it first, unchanged,
    then LHS draws of its own parameters until it has sampling.n_samples runs; the combined peer,
    which has no grid, that many draws."""
    from study.batch.run import plan_tasks
    from study.batch.sampling import draw_peer_points, draw_samples
    from study.config import load_config
    from study.families import family
    from study.loop.build import settled_offset_k
    (tmp_path / "study.toml").write_text('[sampling]\nn_samples = 50\n')
    cfg = load_config(tmp_path)
    assert cfg.study.peers.sampling == "grid+lhs"
    tasks = plan_tasks(cfg, draw_samples(cfg.study.sampling))
    for name, grid_runs in (("thermostat", 42), ("setpoint", 37), ("thermostat-setpoint", 0)):
        points = [t.parameters for t in tasks if t.scenario == name]
        assert len(points) == 50
        grid = family(name).study_points(cfg, "external") if grid_runs else []
        assert points[:grid_runs] == grid and len(grid) == grid_runs
        drawn = draw_peer_points(cfg, family(name).drawn, lambda: settled_offset_k(cfg, "external"),
                                 count=50 - grid_runs)
        assert points[grid_runs:] == drawn
    (tmp_path / "study.toml").write_text('[sampling]\nn_samples = 20\n')
    small = load_config(tmp_path)   # a grid larger than the budget runs whole, without draws
    assert len([t for t in plan_tasks(small, draw_samples(small.study.sampling)) if t.scenario == "thermostat"]) == 42


def test_peer_lhs_gives_each_family_the_budget_of_an_slmpc_scenario(tmp_path):
    """peers.sampling = "lhs": thermostat, set-point and combined peer each get sampling.n_samples
    runs, seeded; the thermostat's band centres lie within [peers.lhs] centre_from_settled_k of
    where the preset's baseline air settles (mechanical: near 7 degC, 3 K above T_ref)."""
    from study.batch.run import plan_tasks
    from study.batch.sampling import draw_samples
    from study.config import load_config
    (tmp_path / "study.toml").write_text('[sampling]\nn_samples = 20\n[peers]\nsampling = "lhs"\n')
    for preset in ("external", "mechanical"):
        cfg = load_config(tmp_path, preset=preset)
        tasks = plan_tasks(cfg, draw_samples(cfg.study.sampling))
        settled = score(cfg, run_one(cfg, "baseline", preset=preset))["settled_air_mean_c"] - 4.0
        for family in ("thermostat", "setpoint", "thermostat-setpoint"):
            points = [t.parameters for t in tasks if t.scenario == family]
            assert len(points) == 20
            assert points == [t.parameters for t in plan_tasks(cfg, draw_samples(cfg.study.sampling))
                              if t.scenario == family]
            for p in points:
                if family == "thermostat":
                    assert settled - 1.0 <= p["centre_offset_k"] <= settled + 1.0
                if family == "thermostat-setpoint":
                    shifted = settled + p["setpoint_offset_k"]
                    assert shifted - 1.0 <= p["centre_offset_k"] <= shifted + 1.0
        if preset == "mechanical":
            assert settled > 2.5
    (tmp_path / "study.toml").write_text('[peers.lhs]\nmin_on_s = [30, 0]\n')
    with pytest.raises(ConfigError, match=r"peers\.lhs\.min_on_s"):
        load_config(tmp_path)


def test_the_report_says_how_the_peers_were_run(tmp_path):
    from study.config import load_config
    from study.report.html import peers_text
    assert "grids, then Latin Hypercube samples of their own parameters up to 300 runs each" in peers_text(load_config(None))
    for mode, fragment in (("grid", "grids alone"), ("lhs", "300 Latin Hypercube samples of each family")):
        (tmp_path / "study.toml").write_text(f'[peers]\nsampling = "{mode}"\n')
        assert fragment in peers_text(load_config(tmp_path))
    (tmp_path / "study.toml").write_text('scenarios = ["clutch-only", "full"]\n')   # the paper's study
    assert peers_text(load_config(tmp_path)) == "none in this study"
