"""Configuration: embedded defaults equal configs/, and bad input is refused with file/key/range."""

from pathlib import Path

import pytest
from typer.testing import CliRunner

from plant.configuration import ConfigError, config_hash, from_mapping
from study.cli import app
from study.config import ResolvedConfig, load_config

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def test_configs_folder_restates_the_embedded_defaults():
    loaded = load_config(REPO / "configs")
    assert loaded == ResolvedConfig()
    assert loaded.hash() == ResolvedConfig().hash()


def test_nested_override_keeps_other_defaults(tmp_path):
    (tmp_path / "plant.toml").write_text("[condenser.core]\nwall_mass_kg = 3.0\n")
    cfg = load_config(tmp_path)
    assert cfg.plant.condenser.core.wall_mass_kg == 3.0
    assert cfg.plant.condenser.core.air_side_ua_w_per_k == ResolvedConfig().plant.condenser.core.air_side_ua_w_per_k
    assert cfg.hash() != ResolvedConfig().hash()


def test_full_setpoint_default_k_tair_is_its_own_and_no_study_task_hashes_it(tmp_path):
    from study.loop.build import parameters_in_effect
    (tmp_path / "mpc.toml").write_text("[weights]\nk_tair_with_setpoint = 100.0\n")
    cfg = load_config(tmp_path)
    assert parameters_in_effect(cfg, "full-setpoint")["k_tair"] == 100.0
    assert parameters_in_effect(cfg, "full-setpoint", {"k_tair": 7.0})["k_tair"] == 7.0
    assert parameters_in_effect(cfg, "full")["k_tair"] == cfg.mpc.weights.k_tair == 10.0
    assert cfg.hash() == ResolvedConfig().hash()   # every study task samples K_Tair


@pytest.mark.parametrize("name, text, fragments", [
    ("plant.toml", "[ambient]\ntemperature_c = 99.0\n",
     ["plant.toml", "ambient.temperature_c", "[-20, 55] degC"]),
    ("plant.toml", "[ambient]\ntemprature_c = 30.0\n",
     ["plant.toml", "unknown key 'ambient.temprature_c'", "temperature_c"]),
    ("plant.toml", "[ambient\ntemperature_c = 30.0\n", ["plant.toml", "malformed TOML"]),
    ("plant.toml", "[refrigerant]\nfluid = \"R22\"\n", ["refrigerant.fluid", "'R134a', 'R1234yf'"]),
    ("plant.toml", "[cabin]\noccupants = 1.5\n", ["cabin.occupants", "expected an integer"]),
    ("mpc.toml", "[horizon]\ncontrol_steps = 20\n", ["mpc.toml", "horizon.control_steps"]),
    ("mpc.toml", "[model]\ndisplacement_min_fraction = 0.0\n", ["mpc.toml", "model.displacement_min_fraction", "above 0"]),
    ("mpc.toml", "[model]\nevaporator_wall_heat_capacity_j_per_k = 0\n",
     ["mpc.toml", "model.evaporator_wall_heat_capacity_j_per_k", "above 0"]),
    ("study.toml", "[sampling.k_w]\nlow = 60.0\nhigh = 10.0\n", ["study.toml", "high > low"]),
    ("study.toml", "scenarios = [\"clutch-only\", \"bogus\"]\n", ["study.toml", "scenarios[1]", "'clutch-only', 'full'"]),
    ("plants.toml", "x = 1\n", ["plants.toml", "unknown configuration file"]),
])
def test_bad_configuration_stops_the_cli_with_exit_2(tmp_path, name, text, fragments):
    (tmp_path / name).write_text(text)
    result = runner.invoke(app, ["simulate", "--config", str(tmp_path)])
    assert result.exit_code == 2
    for fragment in fragments:
        assert fragment in result.output
    with pytest.raises(ConfigError):
        load_config(tmp_path)


def test_missing_config_directory(tmp_path):
    result = runner.invoke(app, ["simulate", "--config", str(tmp_path / "nope")])
    assert result.exit_code == 2 and "does not exist" in result.output


def test_hash_is_stable_and_sensitive():
    a, b = ResolvedConfig(), ResolvedConfig()
    assert a.hash() == b.hash()
    assert config_hash({"x": 1}) != config_hash({"x": 2})


def test_cross_field_check_names_the_file():
    from plant.parameters import PlantConfig
    with pytest.raises(ConfigError, match="f.toml.*baseline.fan_pressure_full_kpa"):
        from_mapping(PlantConfig, {"baseline": {"fan_pressure_full_kpa": 900.0}}, file="f.toml")


@pytest.mark.parametrize("build, key", [
    (lambda: __import__("mpc.parameters", fromlist=["Weights"]).Weights(k_tair=-5.0), "key 'k_tair': -5.0 is out of range"),
    (lambda: __import__("dataclasses").replace(ResolvedConfig().mpc.weights, k_w=float("nan")), "key 'k_w': nan is not finite"),
    (lambda: __import__("dataclasses").replace(ResolvedConfig().plant.cabin, occupants=2.5), "key 'occupants': expected an integer"),
    (lambda: __import__("dataclasses").replace(ResolvedConfig().study, scenarios=("full", "nope")), "key 'scenarios[1]'"),
    (lambda: __import__("dataclasses").replace(ResolvedConfig().mpc.solver, backend="cvx"), "'cvx' is not allowed"),
])
def test_ranges_hold_at_construction_whatever_path_builds_a_configuration(build, key):
    """Validation is not only on the TOML path: a constructor call or dataclasses.replace is
    checked against the same declarations."""
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        build()


def test_an_array_of_tables_loads_checks_and_prints_as_toml():
    """A tables() field (the study's per-scenario weight ranges) reads [[...]] tables, names a bad
    entry's key, and acstudy config prints it as TOML that loads back to the same value."""
    import tomllib
    from plant.configuration import from_mapping, to_toml
    from study.settings import ScenarioRange, StudyConfig
    study = StudyConfig()
    assert study.sampling.scenario_ranges == (ScenarioRange("full-setpoint", "k_dpic", 1.0, 421.697, "log"),)
    text = to_toml(study)
    assert "[[sampling.scenario_ranges]]" in text
    assert from_mapping(StudyConfig, tomllib.loads(text)) == study
    entry = {"scenario": "full", "weight": "k_w", "low": 1.0, "high": -1.0, "scale": "log"}
    with pytest.raises(ConfigError, match=r"sampling\.scenario_ranges\[0\]\.high"):
        from_mapping(StudyConfig, {"sampling": {"scenario_ranges": [entry]}})
    with pytest.raises(ConfigError, match=r"sampling\.scenario_ranges\[0\]': missing scenario, weight;"):
        from_mapping(StudyConfig, {"sampling": {"scenario_ranges": [{"low": 1.0, "high": 5.0, "scale": "log"}]}})
    with pytest.raises(ConfigError, match=r"expected a list of tables \(\[\[sampling\.scenario_ranges\]\]\)"):
        from_mapping(StudyConfig, {"sampling": {"scenario_ranges": 3}})


@pytest.mark.parametrize("section, key, other", [("horizon", "move_response", "rollout"),
                                                 ("solver", "clutch_rounding", "sum-up")])
def test_a_key_added_since_keeps_a_studys_hash_at_its_old_behaviour(tmp_path, monkeypatch, section, key, other):
    """MPC_KEYS_ABSENT_AT: at the value that reproduces what came before the key, the hash is the
    one of the identity without the key (a stored study's folder keeps its hash); any other value
    is another study."""
    import study.config as config_module
    before = config_module.MPC_KEYS_ABSENT_AT[(section, key)]
    (tmp_path / "mpc.toml").write_text(f'[{section}]\n{key} = "{before}"\n')
    cfg = load_config(tmp_path)
    kept = cfg.hash()
    (tmp_path / "mpc.toml").write_text(f'[{section}]\n{key} = "{other}"\n')
    assert load_config(tmp_path).hash() != kept
    identity = ResolvedConfig._identity

    def without_the_key(self):
        table = identity(self)
        table["mpc"][section].pop(key)
        return table
    monkeypatch.setattr(ResolvedConfig, "_identity", without_the_key)
    others = {k: v for k, v in config_module.MPC_KEYS_ABSENT_AT.items() if k != (section, key)}
    monkeypatch.setattr(config_module, "MPC_KEYS_ABSENT_AT", others)
    assert cfg.hash() == kept
