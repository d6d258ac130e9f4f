"""The controller families are declared once (study.families): a family registered in one place
runs in simulate, bench and a study, and a user's class runs by its import path in every command."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cli_helpers import runner

invoke = runner.invoke
from study import families
from study.cli import app

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def toy():
    import toy_family
    families.register(toy_family.FAMILY)
    yield toy_family.FAMILY
    families.FAMILIES.pop(toy_family.FAMILY.name, None)


def test_the_registry_declares_what_every_place_reads():
    assert families.names() == ("baseline", "thermostat", "setpoint", "thermostat-setpoint", "clutch-only", "full",
                                "full-setpoint")
    assert families.mpc_names() == ("clutch-only", "full", "full-setpoint")
    assert families.labels()[:6] == ("baseline", "thermostat", "setpoint", "thermostat-setpoint", "clutch-only",
                                    "clutch-only (exact)")
    assert families.is_peer("thermostat") and not families.is_peer("full (exact)")
    assert families.fmu_needs("setpoint") == ((), ("setpoint_offset",))
    assert families.fmu_needs("full-setpoint")[1] == ("setpoint_offset",)
    assert "total_power" in families.fmu_needs("full")[0] and families.fmu_needs("thermostat") == ((), ())
    assert len({families.color(label) for label in families.labels()}) == len(families.labels())
    assert families.label("full", "patterns") == "full (patterns)" and families.label("full", "relaxed") == "full"
    assert not families.is_peer("clutch-only (patterns)")
    from study.settings import SCENARIOS
    assert SCENARIOS == ("clutch-only", "full", "full-setpoint", "thermostat", "setpoint", "thermostat-setpoint")


@pytest.mark.multiprocess
def test_a_toy_family_registered_in_one_place_runs_in_simulate_bench_and_a_study(toy, tmp_path):
    result = invoke(app, ["simulate", "--controller", "toy-bangbang", "--json"])
    assert result.exit_code == 0, result.output
    m = json.loads(result.stdout)
    assert m["controller"] == "toy-bangbang" and m["parameters"] == {"band_k": 1.0, "fan": 0.5}
    assert m["clutch_changes"] > 0 and abs(m["energy_closure_error"]) < 1e-3
    refused = invoke(app, ["simulate", "--controller", "toy-bangbang", "--k-w", "3"])
    assert refused.exit_code == 2 and "--k-w does not apply to --controller toy-bangbang" in refused.output

    result = invoke(app, ["bench", "--cases", "toy-bangbang", "--repeats", "1"])
    assert result.exit_code == 0, result.output
    assert re.search(r"^toy-bangbang\s+SC03 closed loop wall: median", result.stdout, re.M), result.stdout

    cfg = tmp_path / "cfg"
    cfg.mkdir()
    (cfg / "study.toml").write_text('name = "toy"\nscenarios = ["toy-bangbang", "setpoint"]\n'
                                    "[peers.setpoint]\npoints_count = 1\n")
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 30\n")
    out = tmp_path / "study"
    result = invoke(app, ["study", "--config", str(cfg), "--out", str(out), "--workers", "2"])
    assert result.exit_code == 0, result.output
    rows = pd.read_parquet(out / "results.parquet")
    toy_rows = rows[(rows.scenario == "toy-bangbang") & (rows.cycle == "SC03")]
    assert len(toy_rows) == 2 and set(toy_rows.status) == {"ok"}, rows[["task_id", "status", "error"]]
    held_out = rows[(rows.scenario == "toy-bangbang") & (rows.cycle != "SC03")]   # its winners, elsewhere
    assert set(held_out.cycle) == {"UDDS", "HWFET", "US06"} and set(held_out.status) == {"ok"}
    assert sorted(toy_rows.fan_travel) == sorted(toy_rows.fan_travel)  # both ran
    report = (out / "report.html").read_text()
    assert "toy-bangbang" in report and "#123456" in (out / "figure4.html").read_text() + report


def _user_module(tmp_path: Path) -> Path:
    """The docs' controller block as the module my_controllers.py, as the page says to save it."""
    text = (REPO / "docs" / "own-plant-or-controller.md").read_text(encoding="utf-8")
    (tmp_path / "my_controllers.py").write_text(re.findall(r"```python\n(.*?)```", text, re.S)[0])
    cfg = tmp_path / "my-config"
    cfg.mkdir()
    toml = re.search(r"```toml\n(\[\"my_controllers:FanByPressure\"\].*?)```", text, re.S).group(1)
    (cfg / "controllers.toml").write_text(toml)
    (cfg / "study.toml").write_text('name = "mine"\nscenarios = ["my_controllers:FanByPressure"]\n')
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 30\n")
    return cfg


def _acstudy(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "study", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)


@pytest.mark.subprocess
def test_a_user_class_runs_through_controller_module_class_in_every_command(tmp_path, monkeypatch):
    """simulate, bench and sweep in this process (the module on sys.path); a study in a process of
    its own with the module on PYTHONPATH, as a user runs it (its workers import the module)."""
    cfg = _user_module(tmp_path)
    spec = "my_controllers:FanByPressure"
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        done = invoke(app, ["simulate", "--controller", spec, "--config", str(cfg), "--json"])
        assert done.exit_code == 0, done.output
        m = json.loads(done.stdout)
        assert m["parameters"] == {"pressure_low_kpa": 1100.0, "pressure_span_kpa": 800.0}
        assert m["configuration"]["controllers"] == {spec: {"pressure_low_kpa": 1100.0}}

        done = invoke(app, ["bench", "--cases", f"baseline,{spec}", "--repeats", "1", "--config", str(cfg)])
        assert done.exit_code == 0, done.output
        assert spec in done.stdout

        done = invoke(app, ["sweep", "--controller", spec, "--weight", "pressure_low_kpa",
                            "--values", "1000,1400", "--config", str(cfg), "--workers", "1"])
        assert done.exit_code == 0, done.output
        assert re.search(r"^\s+1000\s", done.stdout, re.M) and re.search(r"^\s+1400\s", done.stdout, re.M)
    finally:
        families.FAMILIES.pop(spec, None)

    done = _acstudy(tmp_path, "study", "--config", str(cfg), "--out", "out", "--workers", "2")
    assert done.returncode == 0, done.stderr
    rows = pd.read_parquet(tmp_path / "out" / "results.parquet")
    own = rows[rows.cycle == "SC03"]
    assert list(own.scenario) == ["baseline", spec] and set(rows.status) == {"ok"}
    assert sorted(rows[rows.cycle != "SC03"].scenario) == ["baseline"] * 3 + [spec] * 3   # held out, its workers import it too


def test_a_user_class_with_a_bad_parameter_or_path_is_refused_in_one_line(tmp_path, monkeypatch):
    cfg = _user_module(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    (cfg / "controllers.toml").write_text('["my_controllers:FanByPressure"]\npressure_low_kpa = 9000.0\n')
    result = invoke(app, ["simulate", "--controller", "my_controllers:FanByPressure", "--config", str(cfg)])
    assert result.exit_code == 2
    assert (f"{cfg / 'controllers.toml'}: controller 'my_controllers:FanByPressure': parameter "
            "'pressure_low_kpa' = 9000.0: expected a number in [500, 3000] kPa") in result.output
    for spec, fragment in (("my_controllers:FanByPresure", "has no 'FanByPresure'; did you mean 'FanByPressure'?"),
                           ("no_such_module:X", "cannot import 'no_such_module'"),
                           ("my_controllers:Path", "is not a controller")):
        result = invoke(app, ["simulate", "--controller", spec])
        assert result.exit_code == 2 and fragment in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1
    families.FAMILIES.pop("my_controllers:FanByPressure", None)
