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
