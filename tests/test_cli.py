"""The simulate command end to end, and bad cycle files through the CLI."""

import json

import pandas as pd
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
