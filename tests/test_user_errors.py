"""User errors (issue 9): each ends in one line 'error: ...' on stderr naming the input and what is
allowed, exit 2, no traceback; where a study directory exists, its files are byte-identical after."""

import errno
import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from study.cli import app
from cli_helpers import checked_copy, refused, snapshot

runner = CliRunner()


def study_config(tmp_path: Path, name: str = "t") -> Path:
    cfg = tmp_path / "cfg"
    cfg.mkdir(exist_ok=True)
    (cfg / "study.toml").write_text(f'name = "{name}"\nscenarios = ["clutch-only"]\nheld_out_cycles = []\n[sampling]\nn_samples = 2\n')
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 30\n")
    return cfg


@pytest.fixture
def finished(clutch_only_finished):
    """This test's own copy of a finished 3-task study (baseline + 2 clutch-only samples, 30 s
    each, as study_config writes), run once per session (conftest.py)."""
    return checked_copy(clutch_only_finished, study_config)


# --- 1. a configuration file that is not UTF-8 -------------------------------------------------

@pytest.mark.parametrize("file, text", [
    ("plant.toml", b"# caf\xe9 au lait\n[simulation]\nrun_length_s = 30\n"),
    ("study.toml", b'name = "t"\nscenarios = ["clutch-only"]\n# \xff\xfe\n'),
])
def test_a_configuration_file_that_is_not_utf8_is_named_with_its_line(tmp_path, file, text):
    cfg = study_config(tmp_path)
    (cfg / file).write_bytes(text)
    refused(["config", "--config", cfg], f"{file}: line ", "is not UTF-8", "must be UTF-8")


# --- 2. a study.json that is not a JSON object ----------------------------------------------------

@pytest.mark.parametrize("command", ["sample", "run", "study"])
@pytest.mark.parametrize("body, kind", [(b"[1, 2]", "an array"), (b'"text"', "a string"), (b"42", "a number"),
                                        (b"null", "null"), (b"\xff{}", "unreadable")])
def test_a_study_json_that_is_not_an_object_is_refused_and_nothing_changes(finished, command, body, kind):
    cfg, out = finished
    original = (out / "study.json").read_bytes()
    (out / "study.json").write_bytes(body)
    try:
        before = snapshot(out)
        refused([command, "--config", cfg, "--out", out], "study.json", kind)
        assert snapshot(out) == before
    finally:
        (out / "study.json").write_bytes(original)


# --- 3. a physically impossible cycle speed ---------------------------------------------------

@pytest.mark.parametrize("column, speed, controller", [
    ("speed_mps", "1e6", "full"),        # was an OSQP failure (non-quasidefinite KKT matrix)
    ("speed_mps", "1e300", "baseline"),  # was an OverflowError in the plant
    ("speed_kph", "541", "clutch-only"),
    ("speed_mph", "336", "baseline"),
])
def test_a_cycle_faster_than_any_road_vehicle_is_refused_naming_the_line(tmp_path, column, speed, controller):
    path = tmp_path / "fast.csv"
    path.write_text(f"time_s,{column}\n0,0\n10,{speed}\n30,0\n")
    refused(["simulate", "--controller", controller, "--cycle", path, "--config", study_config(tmp_path)],
            "fast.csv: line 3", f"'{column}'", "at most 150 m/s")


def test_the_fastest_allowed_speed_still_runs(tmp_path):
    path = tmp_path / "fast.csv"
    path.write_text("time_s,speed_mps\n0,0\n10,150\n30,150\n")
    result = runner.invoke(app, ["simulate", "--cycle", str(path), "--config", str(study_config(tmp_path)), "--json"])
    assert result.exit_code == 0, result.output


# --- 4. sweep values that are not weights -----------------------------------------------------

@pytest.mark.parametrize("extra, fragments", [
    (["--values", "nan"], ("--values 'nan'", "not finite", "[0, 1e+06]")),
    (["--values", "1,inf"], ("--values 'inf'", "not finite")),
    (["--values=-1"], ("--values '-1'", "out of range", "k_w values in [0, 1e+06]")),
    (["--values", "2e6"], ("--values '2e6'", "out of range")),
    (["--values", "1,x"], ("--values 'x'", "not a number")),
    (["--values", ","], ("--values ','", "empty")),  # was joblib's 'n_jobs == 0' traceback
    (["--values", "1", "--fixed", "k_tair=-3"], ("--fixed k_tair '-3'", "out of range", "a value in [0, 1e+06]")),
    (["--values", "1", "--fixed", "k_dpic=nan"], ("--fixed k_dpic 'nan'", "not finite", "[0, 1e+07]")),
    (["--values", "1", "--fixed", "k_tair"], ("--fixed 'k_tair'", "name=number")),
    (["--values", "1", "--fixed", "k_x=3"], ("--fixed 'k_x=3'", "unknown parameter 'k_x'", "k_tair, k_w, k_dpic")),
])
def test_sweep_refuses_values_that_are_not_weights_naming_the_option(tmp_path, extra, fragments):
    refused(["sweep", "--weight", "k_w", *extra, "--config", study_config(tmp_path)], *fragments)


# --- 5. plant-map points that are not speeds, fan speeds or openings --------------------------

@pytest.mark.parametrize("extra, fragments", [
    (["--speeds=-5"], ("--speeds '-5'", "out of range", "speeds [m/s] in [0, 150]")),  # was ZeroDivisionError
    (["--speeds", "nan"], ("--speeds 'nan'", "not finite")),    # was a 'non-physical' row and exit 0
    (["--speeds", "10,inf"], ("--speeds 'inf'", "not finite")),
    (["--speeds", "1e300"], ("--speeds '1e300'", "out of range")),  # was OverflowError
    (["--fans", "nan"], ("--fans 'nan'", "not finite", "fan speeds in [0, 1]")),
    (["--ags", "1.5"], ("--ags '1.5'", "out of range", "AGS openings in [0, 1]")),
    (["--ags", "open"], ("--ags 'open'", "not a number")),
])
def test_plant_map_refuses_points_off_its_ranges_naming_the_option(extra, fragments):
    refused(["plant-map", *extra], *fragments)


# --- 6. an output folder that cannot be written: read-only, or a full disk ---------------------

def failing_writer(code: int):
    def write(path, data):
        raise OSError(code, os.strerror(code))
    return write


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_report_on_a_folder_that_cannot_be_written_names_the_path(finished, monkeypatch, code):
    cfg, out = finished
    before = snapshot(out)
    monkeypatch.setattr("study.batch.files.atomic_write_bytes", failing_writer(code))
    refused(["report", "--config", cfg, "--out", out], f"{out / 'report.html'}: cannot write ({os.strerror(code)})")
    assert snapshot(out) == before


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_simulate_out_on_a_folder_that_cannot_be_written_names_the_path(tmp_path, monkeypatch, code):
    monkeypatch.setattr("plant.files._staged", failing_writer(code))
    out = tmp_path / "sim"
    refused(["simulate", "--config", study_config(tmp_path), "--out", out],
            f"{out / 'trajectory.parquet'}: cannot write ({os.strerror(code)})")
    assert list(out.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@pytest.mark.parametrize("command", ["report", "simulate"])
def test_a_read_only_folder_is_refused_in_one_line(finished, tmp_path, command):
    cfg, out = finished
    target = out if command == "report" else tmp_path / "sim"
    target.mkdir(exist_ok=True)
    before = snapshot(target)
    target.chmod(0o555)
    try:
        refused([command, "--config", cfg, "--out", target], str(target), "writable")
    finally:
        target.chmod(0o755)
    assert snapshot(target) == before


# --- 7. a study name that is not one plain folder under outputs/ -------------------------------

@pytest.mark.parametrize("name", ["x\0y", "../../escape", "..", "", "a/b", "/tmp/abs", ".hidden", "a\\b", "name with space",
                                  "x" * 101])
@pytest.mark.parametrize("command", ["sample", "study", "run", "report"])
def test_a_study_name_that_is_not_a_plain_folder_name_is_refused_and_nothing_is_written(tmp_path, monkeypatch, name, command):
    work = tmp_path / "work" / "deep"
    work.mkdir(parents=True)
    cfg = study_config(tmp_path)
    (cfg / "study.toml").write_text(f'name = {json.dumps(name)}\nscenarios = ["clutch-only"]\n')
    before = snapshot(tmp_path)
    monkeypatch.chdir(work)
    refused([command, "--config", cfg], "study.toml: key 'name'", "not a plain folder name",
            "letters, digits, '.', '_' or '-'")
    assert snapshot(tmp_path) == before and list(tmp_path.rglob("outputs")) == []


@pytest.mark.parametrize("name", ["default", "paper", "t", "run-2.b_3", "x" * 100])
def test_plain_folder_names_are_accepted(tmp_path, name):
    cfg = study_config(tmp_path, name=name)
    result = runner.invoke(app, ["config", "--config", str(cfg), "--section", "study"])
    assert result.exit_code == 0 and f'name = "{name}"' in result.output


# --- 8. a refrigerant charge the plant cannot hold -------------------------------------------

@pytest.mark.parametrize("charge, problem", [
    (0.1, "too little for the evaporator's liquid inventory"),  # said 'lower the charge'
    (0.25, "too little for the evaporator's liquid inventory"),
    (3.0, "too much: the condenser (0.9 L) would be filled with liquid"),
])
def test_a_charge_that_does_not_fit_says_which_way_and_the_range_that_fits(tmp_path, charge, problem):
    cfg = study_config(tmp_path)
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = 30\n[refrigerant]\ncharge_kg = {charge}\n")
    line = refused(["simulate", "--config", cfg], f"refrigerant.charge_kg = {charge:g} kg is {problem}",
                   "charges that fit this plant lie in (")
    low, high = (float(x) for x in line.split("lie in (")[1].split(")")[0].split(", "))
    assert low < 0.6 < high  # the default 0.6 kg fits
    assert not low < charge < high
    for inside in (low * 1.01, high * 0.99):  # the range stated is the one the plant accepts
        (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = 5\n[refrigerant]\ncharge_kg = {inside}\n")
        result = runner.invoke(app, ["simulate", "--config", str(cfg), "--json"])
        assert "charge_kg" not in result.stderr, result.output  # the record on stdout names every key


# --- 9. more workers than tasks ------------------------------------------------------------------

def test_more_workers_than_pending_tasks_start_one_per_task_and_say_so(tmp_path, monkeypatch):
    import study.batch.run
    started = []
    local_results = study.batch.run.local_results
    monkeypatch.setattr("study.batch.run.local_results",
                        lambda fn, jobs, workers: started.append(workers) or local_results(fn, jobs, workers))
    cfg, out = study_config(tmp_path), tmp_path / "study"
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--workers", "512"])
    assert result.exit_code == 0, result.output
    assert "--workers 512: only 3 task(s) to run, starting 3 worker(s)" in result.stderr.splitlines()
    assert started == [3]
    assert json.loads((out / "runs.jsonl").read_text().splitlines()[-1])["workers"] == 3


# --- 10. outputs readable by others, as the umask says ---------------------------------------------

@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_outputs_get_the_mode_the_umask_gives(tmp_path, umask, mode):
    cfg = study_config(tmp_path)
    previous = os.umask(umask)
    try:
        for args in (["sample", "--out", tmp_path / "study"], ["simulate", "--out", tmp_path / "sim"]):
            result = runner.invoke(app, [str(a) for a in [*args, "--config", cfg]])
            assert result.exit_code == 0, result.output
    finally:
        os.umask(previous)
    written = [tmp_path / "study" / n for n in ("study.json", "samples.parquet", "study.lock")]
    written += [tmp_path / "sim" / n for n in ("trajectory.parquet", "metrics.json", "plot.html")]
    assert {p.name: oct(stat.S_IMODE(p.stat().st_mode)) for p in written} == {p.name: oct(mode) for p in written}


# --- 11. a write that fails mid-run: the one-line error alone -------------------------------------

@pytest.mark.multiprocess
def test_a_task_write_failing_mid_run_on_loky_workers_is_one_line_without_a_joblib_warning(tmp_path, monkeypatch):
    import warnings
    cfg, out = study_config(tmp_path), tmp_path / "study"
    (cfg / "study.toml").write_text('name = "t"\nscenarios = ["clutch-only"]\nheld_out_cycles = []\n[sampling]\nn_samples = 12\n')
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    import study.batch.files
    real, writes = study.batch.files.atomic_write_bytes, []

    def disk_fills(path, data):   # the first task's two files fit, then the disk is full
        writes.append(path)
        if len(writes) > 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(path, data)

    monkeypatch.setattr("study.batch.files.atomic_write_bytes", disk_fills)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--workers", "2"])
    assert result.exit_code == 2, result.output
    assert [str(w.message) for w in caught] == []
    errors = [line for line in result.stderr.splitlines() if not line.startswith("[")]   # not the progress line
    assert len(errors) == 1 and errors[0].startswith("error: ") and "No space left on device" in errors[0], result.stderr


# --- 12. numbers in messages and output are plain numbers, not numpy reprs --------------------------

def test_simulate_prints_the_parameters_given_as_plain_numbers(tmp_path):
    result = runner.invoke(app, ["simulate", "--controller", "thermostat", "--upper-band", "2.5", "--min-on", "10",
                                 "--config", str(study_config(tmp_path))])
    assert result.exit_code == 0, result.output
    first = result.stdout.splitlines()[0]
    # every parameter in effect, the defaults too (the record reruns), as plain numbers
    assert first.endswith(", upper_band_k = 2.5, lower_band_k = 0.0, min_on_s = 10.0, min_off_s = 0.0, "
                          "centre_offset_k = 0.0"), first
    assert "{" not in first


@pytest.mark.parametrize("controller, parameters, fragment", [
    ("thermostat", {"upper_band_k": np.float64(52.83)}, "upper_band_k = 52.83: expected a value in [0, 20] K"),
    ("full", {"k_tair": np.float64(-2.5)}, "key 'k_tair': -2.5 is out of range"),
    ("full", {"k_tair": np.str_("ten")}, "key 'k_tair': expected a number"),
])
def test_numpy_values_are_named_as_plain_numbers_in_errors(controller, parameters, fragment):
    from plant.configuration import ConfigError
    from study.config import ResolvedConfig
    from study.loop.build import make_controller
    with pytest.raises(ConfigError) as caught:
        make_controller(ResolvedConfig(), controller, parameters=parameters)
    assert fragment in str(caught.value) and "np." not in str(caught.value), str(caught.value)


def test_numpy_integers_are_numbers_to_the_configuration():
    from study.config import ResolvedConfig
    from study.loop.build import make_controller
    make_controller(ResolvedConfig(), "full", parameters={"k_tair": np.int64(20)})   # was 'expected a number'


# --- 13. a list-valued key given one string -----------------------------------------------------

@pytest.mark.parametrize("key, value, fragments", [
    ("scenarios", '"full"', ["key 'scenarios': expected a list of scenario names, got 'full'",
                             'write scenarios = ["full"]']),
    ("presets", '"external"', ["key 'presets': expected a list of preset names, each one of 'external'"]),
    ("clutch_treatments", "3", ["key 'clutch_treatments': expected a list of clutch treatment names, each one of "
                                "'relaxed', 'exact', 'patterns', got 3"]),
    ("poi_clutch_frequencies_per_min", '"1"', ["key 'poi_clutch_frequencies_per_min': expected a list of numbers"]),
])
def test_a_list_key_given_a_single_value_names_what_the_list_holds(tmp_path, key, value, fragments):
    cfg = study_config(tmp_path)
    (cfg / "study.toml").write_text(f'name = "t"\n{key} = {value}\n')
    line = refused(["sample", "--config", cfg, "--out", tmp_path / "s"], f"{cfg / 'study.toml'}: ", *fragments)
    assert "list of numbers" not in line or key.startswith("poi"), line
    assert not (tmp_path / "s").exists()


# --- 14. a missing cycle is blamed on where it was named --------------------------------------------

@pytest.mark.parametrize("command", ["simulate", "sample"])
def test_a_missing_cycle_named_in_study_toml_names_study_toml_and_its_key(tmp_path, command):
    cfg = study_config(tmp_path)
    (cfg / "study.toml").write_text('name = "t"\nscenarios = ["clutch-only"]\ncycle = "no-such-cycle.csv"\n')
    line = refused([command, "--config", cfg, "--out", tmp_path / "out"],
                   f"{cfg / 'study.toml'}: key 'cycle': 'no-such-cycle.csv' is neither a bundled cycle (sc03, udds, "
                   "hwfet, us06) nor an existing CSV file")
    assert "--cycle" not in line
    # Given on the command line, the option is named, as before.
    refused([command, "--config", cfg, "--cycle", "elsewhere.csv", "--out", tmp_path / "out"],
            "--cycle 'elsewhere.csv': neither a bundled cycle")


# --- 15. --workers that the machine cannot hold, or that outnumber its cores -------------------------

def many_task_study(tmp_path: Path, workers_line: str = "") -> tuple[Path, Path]:
    cfg = study_config(tmp_path)
    (cfg / "study.toml").write_text(f'name = "t"\nscenarios = ["clutch-only"]\n{workers_line}[sampling]\nn_samples = 600\n')
    return cfg, tmp_path / "study"


def test_workers_beyond_the_available_memory_are_refused_before_any_task_runs(tmp_path):
    from study.batch.executors import WORKER_PEAK_GIB, available_memory_bytes
    cfg, out = many_task_study(tmp_path)
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    available = available_memory_bytes()
    if available is None or available > 512 * WORKER_PEAK_GIB * 2**30:
        pytest.skip("this machine holds 512 workers")
    before = snapshot(out)
    line = refused(["run", "--config", cfg, "--out", out, "--workers", "512"],
                   "--workers 512: 512 worker processes would need about 179.2 GiB of memory at their peak "
                   f"({WORKER_PEAK_GIB:g} GiB each), but ", " GiB is available here; use at most ")
    assert int(line.split("use at most ")[1].split()[0]) == int(available // (WORKER_PEAK_GIB * 2**30))
    assert snapshot(out) == before and not (out / "tasks").exists()


@pytest.mark.parametrize("command, extra, named", [
    ("run", ["--workers", "8"], "--workers 8"),
    ("study", [], "study.toml: key 'workers' = 8"),
    ("sweep", ["--weight", "k_tair", "--values", "1,2,3,4,5,6,7,8,9", "--workers", "8"], "--workers 8"),
    ("table2", ["--workers", "8"], "--workers 8"),
])
def test_workers_that_do_not_fit_are_refused_naming_where_the_count_came_from(tmp_path, monkeypatch, command, extra, named):
    cfg, out = many_task_study(tmp_path, "workers = 8\n")
    monkeypatch.setattr("study.batch.executors.available_memory_bytes", lambda: 2 * 2**30)
    monkeypatch.setattr("study.batch.run.run_one", lambda *a, **k: pytest.fail("a task ran"))
    monkeypatch.setattr("study.analyses.paper_tables.run_one", lambda *a, **k: pytest.fail("a task ran"))
    if command == "run":
        assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    args = [command, "--config", cfg, *extra] + (["--out", out] if command in ("run", "study") else [])
    refused(args, f"{named}: 8 worker processes would need about 2.8 GiB of memory at their peak (0.35 GiB each), "
                  "but 2.0 GiB is available here; use at most 5 workers")


@pytest.mark.multiprocess
def test_more_workers_than_cores_run_with_a_one_line_warning(tmp_path, monkeypatch):
    monkeypatch.setattr("study.batch.executors.usable_cores", lambda: 1)
    cfg, out = study_config(tmp_path), tmp_path / "study"
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--workers", "2"])
    assert result.exit_code == 0, result.output
    warnings = [line for line in result.stderr.splitlines() if "warning: --workers" in line]
    assert warnings == ["warning: --workers 2: 2 workers on 1 CPU core(s); they take turns on the cores, "
                        "so more than 1 is no faster"], result.stderr


@pytest.mark.multiprocess
@pytest.mark.waits
def test_local_workers_closed_early_with_results_unread_warn_of_nothing():
    import time
    import warnings
    from study.batch.executors import local_results
    results = local_results(time.sleep, [(0,), (0,), (60,), (60,)], 2)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        next(results)
        time.sleep(2.0)   # the second job finishes, unread, while the long ones run
        started = time.time()
        results.close()
    assert time.time() - started < 30   # the long jobs were stopped, not waited for
    assert [str(w.message) for w in caught] == []
