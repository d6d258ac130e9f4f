"""The analysis commands: sweep, table2, plant-map, mismatch, config, bench."""

import tomllib

import pandas as pd
import pytest
from typer.testing import CliRunner

from study.cli import app

runner = CliRunner()


def short_config(tmp_path, seconds=120):
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {seconds}\n")
    return cfg


def test_sweep_prints_one_line_per_value(tmp_path):
    result = runner.invoke(app, ["sweep", "--weight", "k_dpic", "--values", "1,1000", "--fixed", "k_tair=25,k_w=25",
                                 "--config", str(short_config(tmp_path, 200)), "--workers", "1"])
    assert result.exit_code == 0, result.output
    lines = [l for l in result.output.splitlines() if l.strip() and l.split()[0] in ("1", "1000")]
    assert len(lines) == 2
    freq = [float(l.split()[4]) for l in lines]
    assert freq[0] >= freq[1]


def test_a_setpoint_sweep_also_prints_the_set_points_mean_offset_and_reversals(tmp_path):
    """Full-setpoint's sweep adds the set-point's mean offset and direction changes a minute,
    those of the run's own metrics; a family without the set-point does not print them."""
    from study.loop.build import run_one
    from study.loop.closed_loop import metrics
    from study.config import load_config
    config = short_config(tmp_path, 150)
    result = runner.invoke(app, ["sweep", "--controller", "full-setpoint", "--weight", "k_dsetpoint", "--values",
                                 "30", "--fixed", "k_tair=300,k_w=10", "--config", str(config), "--workers", "1"])
    assert result.exit_code == 0, result.output
    header, line = [l for l in result.output.splitlines() if l.split() and l.split()[0] in ("k_dsetpoint", "30")]
    assert header.split()[-3:] == ["K", "s", "rev/min"]
    m = metrics(run_one(load_config(config), "full-setpoint", "relaxed", {"k_tair": 300.0, "k_w": 10.0, "k_dsetpoint": 30.0}))
    assert [float(x) for x in line.split()[-2:]] == [round(m["setpoint_offset_mean_k"], 2),
                                                     round(m["setpoint_reversals_per_min"], 2)]
    assert m["setpoint_offset_mean_k"] > 0
    plain = runner.invoke(app, ["sweep", "--weight", "k_w", "--values", "10", "--config", str(config), "--workers", "1"])
    assert "rev/min" not in plain.output
    peer = runner.invoke(app, ["sweep", "--controller", "setpoint", "--weight", "setpoint_offset_k", "--values", "2",
                               "--config", str(config), "--workers", "1"])   # a rule-based family with the set-point
    assert peer.exit_code == 0 and "rev/min" in peer.output, peer.output
    assert float([l for l in peer.output.splitlines() if l.split() and l.split()[0] == "2"][0].split()[-2]) == 2.0


@pytest.mark.parametrize("args, fragment", [
    (["--weight", "k_x", "--values", "1"], "expected k_tair, k_w, k_dpic"),
    (["--weight", "k_w", "--values", "one"], "--values 'one': not a number"),
    (["--weight", "k_w", "--values", "1", "--fixed", "k_q=3"], "unknown parameter 'k_q'"),
    (["--weight", "k_w", "--values", "1", "--controller", "baseline"], "has no parameters to sweep"),
])
def test_sweep_rejects_bad_arguments(args, fragment):
    result = runner.invoke(app, ["sweep", *args])
    assert result.exit_code == 2 and fragment in result.output


@pytest.mark.cycle
def test_table2_runs_the_paper_weight_sets(tmp_path):
    csv = tmp_path / "t2.csv"
    result = runner.invoke(app, ["table2", "--config", str(short_config(tmp_path, 60)), "--csv", str(csv)])
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(csv)
    assert len(frame) == 12  # baseline + 6 full + 5 clutch-only weight sets of Table 3
    assert frame.paper_energy_total_kj.iloc[0] == 1262.8
    assert "the paper's Table 2 (GT-Suite, SC03)" in result.output


def test_plant_map_shows_the_ags_effect_at_speed():
    result = runner.invoke(app, ["plant-map", "--speeds", "20", "--fans", "0.3", "--ags", "0,1"])
    assert result.exit_code == 0, result.output
    rows = [l.split() for l in result.output.splitlines()[1:] if l.strip()]
    closed, opened = rows
    assert float(opened[7]) < float(closed[7])      # lower high side with the AGS open
    assert float(opened[6]) > float(closed[6])      # at the cost of drag
    assert runner.invoke(app, ["plant-map", "--fans", "2"]).exit_code == 2


def test_mismatch_reports_errors():
    result = runner.invoke(app, ["mismatch"])
    assert result.exit_code == 0 and "condenser_pressure_rms_kpa" in result.output


def test_config_prints_valid_toml_with_units():
    result = runner.invoke(app, ["config", "--section", "mpc"])
    assert result.exit_code == 0
    parsed = tomllib.loads(result.output)
    assert parsed["horizon"]["prediction_steps"] == 60
    assert "prediction_steps = 60  # steps; a value in [1, 300] steps; 60 s" in result.output
    assert runner.invoke(app, ["config", "--section", "nope"]).exit_code == 2


def test_bench_reports_medians():
    result = runner.invoke(app, ["bench", "--cases", "baseline", "--repeats", "1"])
    assert result.exit_code == 0 and "median" in result.output
    assert runner.invoke(app, ["bench", "--cases", "warp", "--repeats", "1"]).exit_code == 2
    assert runner.invoke(app, ["bench", "--backend", "cplex"]).exit_code == 2


def test_bench_reports_each_phase_and_both_backends(tmp_path):
    """Per-phase medians (plant+loop, linearize, qp_build, solve) that add up to the step."""
    import re
    cfg = short_config(tmp_path, 60)
    for backend in ("osqp", "daqp"):
        result = runner.invoke(app, ["bench", "--cases", "full", "--repeats", "1", "--backend", backend,
                                     "--config", str(cfg)])
        assert result.exit_code == 0, result.output
        assert f"full [{backend}]" in result.output
        phases = dict(re.findall(r"(plant\+loop|linearize|qp_build|solve) ([0-9.]+)", result.output))
        assert set(phases) == {"plant+loop", "linearize", "qp_build", "solve"}
        step = float(re.search(r"controller per step: median ([0-9.]+) ms", result.output).group(1))
        inside = sum(float(phases[p]) for p in ("linearize", "qp_build", "solve"))
        assert 0.5 * step < inside <= 1.05 * step + 0.05


@pytest.mark.compile
@pytest.mark.subprocess
def test_bench_states_the_first_run_compile_cost(tmp_path):
    """--compile-cost times a run against an empty numba cache and again warm: the cold run
    compiles every kernel, so it is the slower, and both figures are printed."""
    import re
    cfg = short_config(tmp_path, 30)
    result = runner.invoke(app, ["bench", "--compile-cost", "--cases", "baseline", "--repeats", "1",
                                 "--config", str(cfg)])
    assert result.exit_code == 0, result.output
    cold, warm = map(float, re.search(r"takes ([0-9.]+) s with an empty numba cache .* and ([0-9.]+) s with "
                                      r"the cache warm", result.output).groups())
    assert cold > warm > 0.0


def test_table1_lists_every_preset_beside_the_paper(tmp_path):
    csv = tmp_path / "t1.csv"
    result = runner.invoke(app, ["table1", "--config", str(short_config(tmp_path, 60)), "--csv", str(csv)])
    assert result.exit_code == 0, result.output
    frame = pd.read_csv(csv)
    assert list(frame.model.str.extract(r"preset (\S+)")[0].dropna()) == ["external", "mechanical", "paper-baseline"]
    assert frame.energy_total_kj.iloc[0] == 1262.8 and (frame.energy_total_kj.iloc[1:] > 0).all()
