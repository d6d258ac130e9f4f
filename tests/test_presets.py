"""Plant presets: they load, name their source, and each runs SC03 in the published bands."""

import pytest

from plant.baseline import BaselineController
from plant.configuration import ConfigError
from plant.drive_cycle import sc03
from plant.parameters import PlantConfig
from plant.presets import DEFAULT_PRESET, PRESETS, preset_config, preset_file, preset_table
from plant.vehicle import VehiclePlant
from study.loop.closed_loop import closed_loop, metrics


@pytest.fixture(scope="module")
def preset_runs():
    runs = {}
    for name in PRESETS:
        cfg = preset_config(name)
        traj = closed_loop(VehiclePlant(cfg), BaselineController(cfg.baseline), sc03(), 596)
        runs[name] = traj, metrics(traj)
    return runs


def test_presets_are_the_documented_three():
    assert list(PRESETS) == ["external", "mechanical", "paper-baseline"]
    assert DEFAULT_PRESET == "external"
    assert preset_table("external") == {}
    assert preset_config("external") == PlantConfig()


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_loads_and_every_value_names_its_source(name):
    assert isinstance(preset_config(name), PlantConfig)
    for line in preset_file(name).read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            assert "#" in line, f"{name}: value without a source comment: {line}"


def test_mechanical_presets_regulate_suction_with_frost_protection():
    for name in ("mechanical", "paper-baseline"):
        cfg = preset_config(name)
        assert cfg.displacement_control.regulated == "suction_pressure"
        assert cfg.frost_protection.enabled
    mechanical, paper = preset_table("mechanical"), preset_table("paper-baseline")
    assert {k: v for k, v in paper.items() if k in mechanical} == mechanical
    assert preset_config("paper-baseline").baseline.fan_minimum_when_on == 1.0
    assert preset_config("paper-baseline").baseline.ags_open_fraction == 1.0


def test_unknown_preset_names_the_allowed_ones():
    with pytest.raises(ConfigError, match="'paper'.*external, mechanical, paper-baseline"):
        preset_config("paper")


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_energy_closes_over_sc03(preset_runs, name):
    from tests.test_plant import assert_energy_closes
    assert_energy_closes(*preset_runs[name])


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_preset_pressures_stay_in_published_r134a_bands(preset_runs, name):
    df = preset_runs[name][0].to_frame()
    late = df[df.time_s >= 60]  # "once pulled down"
    assert 1000 <= late.condenser_pressure_kpa.min() and late.condenser_pressure_kpa.max() <= 2200
    assert 200 <= late.evaporator_pressure_kpa.min() and late.evaporator_pressure_kpa.max() <= 450


def test_paper_baseline_fan_costs_more_than_mechanical(preset_runs):
    # Same plant, wasteful fan: more fan energy, a cooler condenser and less compressor work.
    mech, paper = preset_runs["mechanical"][1], preset_runs["paper-baseline"][1]
    assert paper["energy_fan_kj"] > mech["energy_fan_kj"]
    assert paper["energy_compressor_kj"] < mech["energy_compressor_kj"]
