"""The simulate command end to end, and bad cycle files through the CLI."""

import json

import pandas as pd
import pytest
from typer.testing import CliRunner

from study.cli import app

runner = CliRunner()


def test_simulate_baseline_json_and_outputs(tmp_path):
    result = runner.invoke(app, ["simulate", "--controller", "baseline", "--json", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    m = json.loads(result.output)
    assert m["controller"] == "baseline" and m["clutch_changes"] == 0
    assert 600 <= m["energy_total_kj"] <= 2000
    frame = pd.read_parquet(tmp_path / "trajectory.parquet")
    assert len(frame) == 596 and frame["clutch_command"].eq(1).all()
    html = (tmp_path / "plot.html").read_text()
    assert "Plotly.newPlot" in html and '<script src="http' not in html  # self-contained
    assert json.loads((tmp_path / "metrics.json").read_text())["config_hash"] == m["config_hash"]


def test_simulate_prints_a_table():
    result = runner.invoke(app, ["simulate"])
    assert result.exit_code == 0
    assert "T_eao RMSE" in result.output and "W_T [kJ]" in result.output


def test_bad_cycle_file_exit_2(tmp_path):
    path = tmp_path / "bad.csv"
    path.write_text("time_s,speed_mph\n0,0\n1,-5\n")
    result = runner.invoke(app, ["simulate", "--cycle", str(path)])
    assert result.exit_code == 2
    assert "bad.csv" in result.output and "negative speed" in result.output


def test_custom_cycle_runs(tmp_path):
    path = tmp_path / "short.csv"
    path.write_text("time_s,speed_kph\n0,0\n100,50\n200,0\n")
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "plant.toml").write_text("[simulation]\nrun_length_s = 200\n")
    result = runner.invoke(app, ["simulate", "--cycle", str(path), "--config", str(tmp_path / "cfg"), "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["run_length_s"] == 200


def test_help_shows_flags_without_a_value_and_units_as_written():
    for command in ("simulate", "plant-map", "report", "study", "run"):
        result = runner.invoke(app, [command, "--help"])
        assert result.exit_code == 0 and "<bool>" not in result.output, (command, result.output)
    assert "--json " in runner.invoke(app, ["simulate", "--help"]).output
    assert "[m/s]" in runner.invoke(app, ["plant-map", "--help"]).output
    assert "minimum clutch on time [s]" in " ".join(runner.invoke(app, ["simulate", "--help"]).output.split())
    assert runner.invoke(app, ["simulate", "--json", "true"]).exit_code == 2  # a flag takes no value


def test_a_pulldown_that_never_happens_reads_never(tmp_path):
    (tmp_path / "plant.toml").write_text("[simulation]\nrun_length_s = 20\n")
    result = runner.invoke(app, ["simulate", "--config", str(tmp_path)])
    assert result.exit_code == 0, result.output
    line = next(l for l in result.output.splitlines() if l.startswith("within 3 K of T_ref"))
    assert line.split()[-1] == "never"
    assert "controller median" not in result.output  # SLMPC-only lines stay hidden for rule-based runs
    m = json.loads(runner.invoke(app, ["simulate", "--config", str(tmp_path), "--json"]).stdout,
                   parse_constant=lambda name: pytest.fail(f"{name} is not JSON"))
    assert m["pulldown_time_s"] is None


def test_simulate_passes_full_setpoints_move_weight_and_a_lighter_one_moves_the_setpoint_more(tmp_path):
    (tmp_path / "plant.toml").write_text("[simulation]\nrun_length_s = 120\n")
    runs = {}
    for weight in ("10", "1e6"):
        result = runner.invoke(app, ["simulate", "--controller", "full-setpoint", "--k-dsetpoint", weight,
                                     "--config", str(tmp_path), "--json"])
        assert result.exit_code == 0, result.output
        runs[weight] = json.loads(result.stdout)
        assert runs[weight]["parameters"]["k_dsetpoint"] == float(weight)
    assert runs["10"]["setpoint_reversals_per_min"] > runs["1e6"]["setpoint_reversals_per_min"]
