"""Misuse found by trying the tool as a new user would: short runs, output folders, records that
rerun, the scored model, one-line option errors, empty peer grids. Each ends in one line
'error: ...' (exit 2) or, where the run is valid, in a result and at most one warning line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from study.cli import app
from cli_helpers import refused

runner = CliRunner()


def config_dir(tmp_path: Path, **files: str) -> Path:
    cfg = tmp_path / "cfg"
    cfg.mkdir(exist_ok=True)
    for name, text in files.items():
        (cfg / f"{name}.toml").write_text(text)
    return cfg


# --- short runs ---------------------------------------------------------------------------------

@pytest.mark.parametrize("seconds", ["-5", "0.4"])
def test_oracle_refuses_a_run_shorter_than_one_control_step(seconds):
    refused(["oracle", "--run-length", seconds], f"--run-length = {seconds} s", "one 1-s control step")


def test_plant_toml_run_shorter_than_one_step_is_refused_naming_the_file(tmp_path):
    cfg = config_dir(tmp_path, plant="[simulation]\nrun_length_s = 0.4\n")
    refused(["simulate", "--config", cfg], str(cfg / "plant.toml"), "simulation.run_length_s = 0.4 s",
            "at least 1 s")


def test_a_cycle_shorter_than_one_step_is_refused_naming_it(tmp_path):
    csv = tmp_path / "blip.csv"
    csv.write_text("time_s,speed_mph\n0,0\n0.3,1\n")
    refused(["simulate", "--cycle", csv], "cycle blip lasts 0.3 s", "control step")


def test_a_run_inside_the_pulldown_warns_once_how_settled_metrics_are_reported(tmp_path):
    cfg = config_dir(tmp_path, plant="[simulation]\nrun_length_s = 30\n")
    result = runner.invoke(app, ["simulate", "--json", "--config", str(cfg)])
    assert result.exit_code == 0, result.output
    warning = result.stderr.strip().splitlines()
    assert len(warning) == 1 and warning[0].startswith("warning: runs last 30 s"), result.stderr
    assert "study.settled_from_s = 60 s" in warning[0] and "NaN" in warning[0]
    m = json.loads(result.stdout)
    # What the warning says is what the record holds.
    assert m["rmse_settled_c"] is None and m["settled_air_mean_c"] is None
    assert m["settled_max_condenser_pressure_kpa"] is None
    assert m["seconds_warm_s"] == 0 and m["fan_reversals_per_min"] == 0 and m["ags_reversals_per_min"] == 0
    assert m["rmse_c"] > 0


def test_a_run_past_the_pulldown_does_not_warn(tmp_path):
    cfg = config_dir(tmp_path, plant="[simulation]\nrun_length_s = 61\n")
    result = runner.invoke(app, ["simulate", "--json", "--config", str(cfg)])
    assert result.exit_code == 0 and result.stderr == "", result.output
    assert json.loads(result.stdout)["rmse_settled_c"] is not None


# --- output folders -----------------------------------------------------------------------------

def test_simulate_out_on_a_full_disk_writes_all_or_nothing(tmp_path, monkeypatch):
    """The disk fills while the second of the three files is written: none of them is left."""
    import errno
    import os

    import plant.files
    staged = plant.files._staged
    calls = []

    def fills_up(path, data):
        calls.append(path.name)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return staged(path, data)

    monkeypatch.setattr("plant.files._staged", fills_up)
    cfg = config_dir(tmp_path, plant="[simulation]\nrun_length_s = 5\n")
    out = tmp_path / "sim"
    out.mkdir()
    (out / "metrics.json").write_text("an earlier run's")
    refused(["simulate", "--config", cfg, "--out", out], f"{out / 'metrics.json'}: cannot write (No space")
    assert calls == ["trajectory.parquet", "metrics.json"]
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]
    assert (out / "metrics.json").read_text() == "an earlier run's"


def test_simulate_out_through_a_file_is_refused_before_the_run(tmp_path, monkeypatch):
    """--out is checked before the simulation: the closed loop never starts."""
    monkeypatch.setattr("study.loop.build.closed_loop", lambda *a, **k: pytest.fail("the run started"))
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    refused(["simulate", "--out", blocker / "sim"], "--out", "is not a folder")


def test_simulate_out_on_a_read_only_file_system_is_refused_before_the_run(tmp_path, monkeypatch):
    import errno
    import os
    import tempfile

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr("study.loop.build.closed_loop", lambda *a, **k: pytest.fail("the run started"))
    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    refused(["simulate", "--out", tmp_path / "new" / "sim"], "--out", f"cannot write in {tmp_path}",
            "Read-only file system")
    assert not (tmp_path / "new").exists()


# --- records that rerun -------------------------------------------------------------------------

RESULTS = ("energy_total_kj", "rmse_c", "clutch_changes", "fan_travel", "ags_travel", "max_slack_kpa")


def rerun(record: dict, controller: str, clutch: str, parameters: dict, cycle: str | None = None) -> dict:
    """The run again from its record; ``cycle``: a held-out row's bundled cycle (its row names it)."""
    from study.batch.held_out import held_out_config
    from study.config import ResolvedConfig
    from study.loop.build import run_one, score
    config = ResolvedConfig.from_record(record)
    if cycle is not None:
        config = held_out_config(config, cycle)
    return score(config, run_one(config, controller, clutch, parameters))


@pytest.mark.parametrize("args", [
    ["--controller", "full", "--k-w", "12.345678901234567"],
    ["--controller", "thermostat", "--upper-band", "0.3"],
])
def test_a_printed_simulate_record_reruns_exactly(tmp_path, args):
    """Weights off the defaults, an mpc.toml setting and a plant setting, all in the record."""
    cfg = config_dir(tmp_path, plant="[simulation]\nrun_length_s = 25\n[cabin]\nglazing_area_m2 = 2.6125\n",
                     mpc="[weights]\nk_dfan = 777.0\n")
    result = runner.invoke(app, ["simulate", "--json", "--config", str(cfg), *args])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout)
    configuration = record["configuration"]
    assert configuration["mpc"]["weights"]["k_dfan"] == 777.0
    assert configuration["plants"]["external"]["cabin"]["glazing_area_m2"] == 2.6125
    if record["controller"] == "full":  # every studied weight in effect, the given one at full precision
        assert record["parameters"] == {"k_tair": 10.0, "k_w": 12.345678901234567, "k_dpic": 1e6}
    else:
        assert record["parameters"] == {"upper_band_k": 0.3, "lower_band_k": 0.0, "min_on_s": 0.0, "min_off_s": 0.0,
                                        "centre_offset_k": 0.0}
    again = rerun(configuration, record["controller"], record["clutch"] if record["clutch"] != "-" else "relaxed",
                  record["parameters"])
    for key in RESULTS:
        assert again[key] == record[key], key
    from study.config import ResolvedConfig
    assert ResolvedConfig.from_record(configuration).hash() == record["config_hash"]


def test_a_study_row_reruns_exactly_from_study_json(tmp_path):
    cfg = config_dir(tmp_path, study='name = "r"\nscenarios = ["full", "thermostat"]\n[sampling]\nn_samples = 2\n'
                     '[peers.thermostat]\nupper_band_k = [0.5]\nlower_band_k = [0.25]\n',
                     plant="[simulation]\nrun_length_s = 20\n")
    out = tmp_path / "study"
    for command in (["sample"], ["run", "--workers", "1"]):
        result = runner.invoke(app, [*command, "--config", str(cfg), "--out", str(out)])
        assert result.exit_code == 0, result.output
    import pandas as pd
    from study import families
    from study.loop.build import PARAMETER_COLUMNS
    record = json.loads((out / "study.json").read_text())["config"]
    rows = pd.read_parquet(out / "results.parquet")
    for row in rows[rows.scenario.isin(["full", "thermostat"])].itertuples():
        declared = families.family(row.scenario).parameters
        parameters = {k: getattr(row, k) for k in declared}
        assert set(declared) <= set(PARAMETER_COLUMNS)
        held_out = row.cycle != record["cycle"]["name"]   # a winner scored on another cycle
        again = rerun(record, row.scenario, row.clutch if row.clutch != "-" else "relaxed", parameters,
                      cycle=row.cycle.lower() if held_out else None)
        for key in RESULTS:
            assert again[key] == getattr(row, key), (row.task_id, key)
    assert (rows.cycle != record["cycle"]["name"]).any()   # held-out rows were among them


def test_a_record_of_another_cycle_content_is_refused():
    from plant.configuration import ConfigError
    from study.config import ResolvedConfig, load_config
    record = load_config(None).as_dict()
    record["cycle"]["sha256"] = "0" * 16
    with pytest.raises(ConfigError, match="cycle SC03 has content"):
        ResolvedConfig.from_record(record)


# --- mismatch scores the model the configuration selects ----------------------------------------

def mismatch(*args: str) -> tuple[str, dict]:
    result = runner.invoke(app, ["mismatch", *args])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    return lines[0], {l.split()[0]: float(l.split()[1]) for l in lines[2:]}


def test_mismatch_scores_the_default_controllers_model_and_names_it():
    REPO = Path(__file__).resolve().parents[1]
    default_name, default = mismatch()
    assert default_name.startswith("model plant: the 5-state structured model, identified")
    paper_name, paper = mismatch("--model", "paper")
    assert paper_name.startswith("model paper: the 2-state model")
    assert mismatch("--model", "plant")[1] == default
    # The structured model reads the outlet air off its sensed state; the paper's is ~5 K off.
    assert abs(default["air_out_bias_k"]) < 0.1 < 3 < abs(paper["air_out_bias_k"])
    assert default["evaporator_pressure_rms_kpa"] != paper["evaporator_pressure_rms_kpa"]
    # configs/paper's controller uses the paper's model, with its Euler steps.
    config_name, _ = mismatch("--config", str(REPO / "configs" / "paper"))
    assert config_name.startswith("model paper:") and config_name.endswith("euler discretization")


# --- one-line option errors ---------------------------------------------------------------------

@pytest.mark.parametrize("args, expected", [
    (["simulate", "--controller", "ful"], "--controller 'ful': expected one of baseline, thermostat, setpoint, thermostat-setpoint, "
                                          "clutch-only, full, full-setpoint or package.module:Class; did you mean 'full'?"),
    (["simulate", "--clutch=exakt"], "--clutch 'exakt': expected one of relaxed, exact, patterns; did you mean 'exact'?"),
    (["simulate", "--preset", "mechanicl"], "did you mean 'mechanical'?"),
    (["simulate", "--cycle", "uds"], "did you mean 'udds'?"),
    (["simulate", "--k-w", "abc"], "--k-w 'abc': not a number"),
    (["run", "--workers", "0"], "--workers '0': expected at least 1"),
    (["table2", "--workers", "two"], "--workers 'two': not an integer"),
    (["simulate", "--k-ww", "3"], "no such option --k-ww; did you mean --k-w?"),
    (["simlate"], "no such command 'simlate'; expected one of simulate,"),
    (["sweep"], "missing option --weight (see 'acstudy sweep --help')"),
])
def test_bad_option_values_are_one_line_naming_the_option_and_what_is_allowed(args, expected):
    line = refused(args, expected)
    assert "Value error" not in line and "Usage:" not in line


def test_the_console_entry_point_prints_the_same_one_line(tmp_path):
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-m", "study", "simulate", "--controller", "ful"],
                          capture_output=True, text=True)
    assert done.returncode == 2 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        "error: --controller 'ful': expected one of baseline, thermostat, setpoint, thermostat-setpoint, "
        "clutch-only, full, "
        "full-setpoint or package.module:Class; did you mean 'full'?"]


def test_help_and_no_arguments_still_show_the_help():
    assert runner.invoke(app, ["--help"]).exit_code == 0
    bare = runner.invoke(app, [])
    assert "Usage: " in bare.output and "simulate" in bare.output


# --- Ctrl-C while the command line loads ----------------------------------------------------------

@pytest.mark.subprocess
@pytest.mark.parametrize("delay_s", [0.3, 0.6, 1.0])
def test_an_interrupt_while_acstudy_starts_is_one_line_and_status_130(tmp_path, delay_s):
    """SIGINT at a few moments of the ~1-s start-up (imports of numpy, numba, typer, the plant,
    then run's own imports): never a traceback, always status 130 and one line. (Python's own
    start-up, the first ~0.1 s before acstudy's code runs, is outside what acstudy can catch.)"""
    import signal
    import subprocess
    import sys
    import time
    proc = subprocess.Popen([sys.executable, "-m", "study", "run", "--out", str(tmp_path / "s")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    if proc.returncode == 2 or "no study here" in err:
        # start-up finished first on a fast machine: run refused the empty folder (and the
        # interrupt, if it came as run exited, ended it by SIGINT after that one line)
        pytest.skip(f"acstudy started within {delay_s} s: {err.strip()}")
    # 130, or ended by SIGINT, which a shell reports as the same 130. Measured under load: 2 of 24
    # interrupts printed the one line and then ended by SIGINT instead of exit(130); CPython can
    # re-raise SIGINT at exit after a KeyboardInterrupt (why it does so here is not established).
    assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: interrupted")
    assert not (tmp_path / "s").exists()


# --- empty peer grids -----------------------------------------------------------------------------

@pytest.mark.parametrize("grid, fragments", [
    ("upper_band_k = []", ("key 'peers.thermostat.upper_band_k' is empty", "no runs")),
    ("lower_band_k = []", ("key 'peers.thermostat.lower_band_k' is empty",)),
    ("upper_band_k = [0]\nlower_band_k = [0]", ("make no band wider than 0 K", "no runs")),
])
@pytest.mark.parametrize("command", ["sample", "study"])
def test_an_empty_thermostat_grid_is_refused_before_anything_runs(tmp_path, grid, fragments, command):
    cfg = config_dir(tmp_path, study=f'name = "e"\nscenarios = ["thermostat"]\n[peers.thermostat]\n{grid}\n')
    refused([command, "--config", cfg, "--out", tmp_path / "s"], str(cfg / "study.toml"), *fragments)
    assert not (tmp_path / "s").exists()


def test_a_thermostat_grid_with_one_band_above_zero_runs_that_band():
    from study.settings import ThermostatGrid
    assert [p["upper_band_k"] for p in ThermostatGrid(upper_band_k=(0.0, 0.5), lower_band_k=(0.0,)).points()] == [0.5]


def test_sc03_by_name_runs_596_s_and_its_file_by_path_600_s_as_the_readme_says():
    from plant.drive_cycle import resolve_cycle
    path = Path(__file__).resolve().parents[1] / "plant" / "data" / "sc03.csv"
    assert resolve_cycle("sc03").run_length_s() == 596.0
    assert resolve_cycle(str(path)).run_length_s() == 600.0
    assert resolve_cycle(str(path)).run_length_s(596.0) == 596.0
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text().split())   # however it wraps
    assert "`--cycle sc03` runs the published 596 s" in readme and "the same file as a path runs to 600 s" in readme


# --- text that matches the code ---------------------------------------------------------------------

def test_nothing_users_read_cites_files_they_do_not_have():
    """The configuration comments, docstrings and docs cite the README or a docstring, never the
    team's design notes outside the repository."""
    import re
    root = Path(__file__).resolve().parents[1]
    cited = []
    for folder in ("plant", "mpc", "study", "configs", "docs"):
        for path in (root / folder).rglob("*"):
            if path.suffix in (".py", ".toml", ".md") and re.search(r"DESIGN\.md|STYLE\.md|\.\./shared/", path.read_text()):
                cited.append(str(path.relative_to(root)))
    if re.search(r"DESIGN\.md|STYLE\.md|\.\./shared/", (root / "README.md").read_text()):
        cited.append("README.md")
    result = runner.invoke(app, ["config", "--section", "mpc"])
    assert "DESIGN.md" not in result.stdout
    assert cited == []


def test_the_oracle_states_its_measured_cost_a_step():
    text = " ".join(runner.invoke(app, ["oracle", "--help"]).stdout.split())
    assert "about 0.02 s a step" in text and "0.3-0.7" not in text


def test_an_import_that_an_interrupt_broke_ends_as_the_interrupt(monkeypatch):
    """Ctrl-C inside an extension module's initialisation raises ImportError('initialization
    failed') from the KeyboardInterrupt (seen once, in a full test run, at 1.0 s): it ends
    as an interrupt, one line and status 130; any other ImportError is not swallowed."""
    import signal
    from study.cli import app
    from study.cli.errors import _caused_by_interrupt
    try:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise ImportError("initialization failed") from interrupt
    except ImportError as exc:
        assert _caused_by_interrupt(exc)
    assert not _caused_by_interrupt(ImportError("no module named x"))
    import study.loop.build as build

    def broken(*args, **kwargs):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise ImportError("initialization failed") from interrupt
    monkeypatch.setattr(build, "run_one", broken)
    result = CliRunner().invoke(app, ["simulate"])
    assert result.exit_code == 128 + signal.SIGINT, result.output
    assert result.output.strip() == "error: interrupted; no output was left half-written"


def test_the_oracles_comfort_search_refuses_a_zero_k_tair():
    refused(["oracle", "--match-comfort", "baseline", "--k-tair", "0"], "--match-comfort", "--k-tair > 0")
