"""The FMU plant: the bundled plant exported with pythonfmu and run through FMPy must give the
direct run's results; every way an FMU or its map can be wrong exits 2 with one line and writes
nothing."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from study.cli import app

pytest.importorskip("fmpy")
pytest.importorskip("pythonfmu")

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
SLAVE = ROOT / "tests" / "fmu" / "acstudy_vehicle_plant.py"
MAP = ROOT / "configs" / "fmu" / "bundled-plant.toml"
#: Metrics that time the run, not its physics.
TIMING = {"wall_time_s", "controller_time_median_ms", "controller_time_p95_ms", "config_hash"}


@pytest.fixture(scope="session")
def bundled_fmu(tmp_path_factory) -> Path:
    """The bundled plant as a co-simulation FMU, built once per test run."""
    out = tmp_path_factory.mktemp("fmu")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(SLAVE), "-d", str(out)],
                   check=True, capture_output=True)
    return out / "AcstudyVehiclePlant.fmu"


@pytest.fixture
def fresh_workers():
    """Worker processes see the environment they were started with: a test that sets one for the
    FMU starts fresh loky workers, and leaves none behind for later tests."""
    from joblib.externals.loky import get_reusable_executor
    get_reusable_executor().shutdown(wait=True)
    yield
    get_reusable_executor().shutdown(wait=True)


def short_config(tmp_path: Path, seconds: int) -> Path:
    cfg = tmp_path / "cfg"
    cfg.mkdir(exist_ok=True)
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {seconds}\n")
    return cfg


def sampled_study(tmp_path: Path, fmu: Path, *, scenarios: str = '"full"', n_samples: int = 1,
                  run_length_s: int = 20) -> list[str]:
    """A small study's configuration, sampled for the FMU ``fmu``: the arguments that run it."""
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    (cfg / "study.toml").write_text(f'name = "f"\nscenarios = [{scenarios}]\nheld_out_cycles = []\n[sampling]\nn_samples = {n_samples}\n')
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {run_length_s}\n")
    args = ["--config", str(cfg), "--out", str(tmp_path / "s"), "--plant", f"fmu:{fmu}", "--plant-map", str(MAP)]
    assert runner.invoke(app, ["sample", *args]).exit_code == 0
    return args


def simulate(*args) -> dict:
    result = runner.invoke(app, ["simulate", "--json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.output)


def rewritten(source: Path, target: Path, edit) -> Path:
    """A copy of the FMU ``source`` with each member passed through ``edit(name, data)`` ->
    (name, data) or None (dropped)."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for info in src.infolist():
            kept = edit(info.filename, src.read(info.filename))
            if kept is not None:
                dst.writestr(kept[0], kept[1])
    return target


@pytest.mark.parametrize("controller", ["baseline", "full"])
def test_bundled_plant_through_the_fmu_matches_the_direct_run(bundled_fmu, controller):
    """Every metric within 1e-9 relative (units converted there and back: degC, bar, kJ/kg)."""
    direct = simulate("--controller", controller)
    through = simulate("--controller", controller, "--plant", f"fmu:{bundled_fmu}", "--plant-map", str(MAP))
    for key, value in direct.items():
        if key in TIMING or not isinstance(value, float):
            continue
        assert through[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    assert through["config_hash"] != direct["config_hash"]  # the FMU is part of the identity
    assert (direct["plant"], through["plant"]) == ("bundled", "fmu:AcstudyVehiclePlant")


@pytest.mark.multiprocess
@pytest.mark.fmu
@pytest.mark.report
def test_small_study_runs_through_the_fmu_in_parallel_and_records_its_identity(tmp_path, bundled_fmu):
    cfg = tmp_path / "cfg"
    cfg.mkdir()
    (cfg / "study.toml").write_text('name = "f"\nscenarios = ["clutch-only", "full"]\nheld_out_cycles = []\n[sampling]\nn_samples = 2\n')
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 40\n")
    out = tmp_path / "study"
    fmu = ["--plant", f"fmu:{bundled_fmu}", "--plant-map", str(MAP)]
    for command in (["sample"], ["run", "--workers", "2"]):
        result = runner.invoke(app, [*command, "--config", str(cfg), "--out", str(out), *fmu])
        assert result.exit_code == 0, result.output
    rows = pd.read_parquet(out / "results.parquet")
    assert (rows.status == "ok").all() and len(rows) == 1 + 2 * 2   # baseline, 2 samples x 2 scenarios
    identity = json.loads((out / "study.json").read_text())
    assert "AcstudyVehiclePlant" in json.dumps(identity)
    report = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out), *fmu])
    assert report.exit_code == 0, report.output
    assert "the FMU plant AcstudyVehiclePlant" in (out / "report.html").read_text()
    # The same study without the FMU is another configuration: refused, files untouched.
    before = (out / "results.parquet").read_bytes()
    again = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--workers", "1"])
    assert again.exit_code == 2, again.output
    assert (out / "results.parquet").read_bytes() == before


#: Runs of the exit test, two at a time (the crash shows under load).
EXIT_RUNS = 24
#: glibc without its per-thread cache and with fast bins up to 160 bytes: more free chunks are
#: consolidated at exit, so a damaged one is found more often.
STRICT_MALLOC = "glibc.malloc.tcache_count=0:glibc.malloc.mxfast=160"


@pytest.mark.subprocess
def test_a_process_that_ran_the_fmu_exits_cleanly(tmp_path, bundled_fmu):
    """pythonfmu's binary reset its interpreter state at process exit after the C++ runtime had
    freed it, writing into freed heap memory; glibc then aborted in a later free ("corrupted
    double-linked list", exit 134). Every run must exit 0 (plant/fmu.py, ``_release_at_exit``).

    The write happens in every run, the abort only where the heap's layout has a free at exit
    consolidate the damaged chunk, and the layout hardly varies between runs of one FMU build
    (unfixed, two at once: one build aborted in 1-5 of 20 runs, two others in 0 of 20). So each
    run pads the environment (copied to the heap at start) by another length, and one run of each
    pair uses STRICT_MALLOC: then 1-3 of 20 runs aborted with each build, and a 32-run version of
    this test, unfixed, failed in 1 of 3 sessions (2 of 96 runs). The next test sees the cause
    itself, every time."""
    import os
    command = [sys.executable, "-m", "study", "simulate", "--controller", "baseline", "--plant", f"fmu:{bundled_fmu}",
               "--plant-map", str(MAP)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    failures = []
    for run in range(0, EXIT_RUNS, 2):
        pair = []
        for i, extra in enumerate(({}, {"GLIBC_TUNABLES": STRICT_MALLOC})):
            extra = {**extra, "ACSTUDY_TEST_HEAP_PAD": "x" * ((run + i) * 397 % 4000)}
            # Output to files: libgfortran, whose buffer frees find the damage at exit, buffers files only.
            err = tmp_path / f"err-{run + i}"
            with open(tmp_path / f"out-{run + i}", "w") as out, open(err, "w") as errors:
                pair.append((subprocess.Popen(command, cwd=ROOT, env={**env, **extra}, stdout=out, stderr=errors), err))
        for process, err in pair:
            if process.wait(timeout=300) != 0:
                failures.append(f"exit {process.returncode}: {err.read_text().strip().splitlines()[-1:]}")
    assert not failures, f"{len(failures)} of {EXIT_RUNS} runs failed: {failures}"


#: gdb: at each call of pythonfmu's unload hook, the control block its static shared_ptr holds and
#: the caller (ctypes for ours at interpreter exit, _dl_call_fini for the binary's own at exit).
HOOK_GDB = """set pagination off
set confirm off
set breakpoint pending on
break finalizePythonInterpreter
commands
silent
printf "HOOK %#lx\\n", *(long *)((char *)&'(anonymous namespace)::pyState' + 8)
bt 2
continue
end
run
"""


@pytest.mark.subprocess
def test_pythonfmu_state_is_released_before_the_c_runtime_exits(tmp_path, bundled_fmu):
    """The cause of the crash at exit, seen in every run (with gdb; skipped without it). When
    ``_dl_fini`` calls pythonfmu's unload hook, the static shared_ptr it resets must be empty.
    Unfixed it still pointed at its control block, which ``exit()`` had already freed with the
    C++ statics (valgrind: "Invalid read of size 4 at finalizePythonInterpreter ... 8 bytes inside
    a block of size 128 free'd"), and the hook decremented the use count in that freed block."""
    import os
    import re
    import shutil
    gdb = shutil.which("gdb")
    if gdb is None:
        pytest.skip("needs gdb")
    script = tmp_path / "hook.gdb"
    script.write_text(HOOK_GDB)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    done = subprocess.run([gdb, "-q", "-batch", "-x", str(script), "--args", sys.executable, "-m", "study",
                           "simulate", "--controller", "baseline", "--config", str(short_config(tmp_path, 10)),
                           "--plant", f"fmu:{bundled_fmu}", "--plant-map", str(MAP)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    calls = re.findall(r"^HOOK (\S+)\n#0 [^\n]*\n#1 [^\n]* in (\S+)", done.stdout, re.M)
    if not calls:
        pytest.skip(f"gdb could not stop in pythonfmu's hook (ptrace refused, or a stripped binary): "
                    f"{(done.stderr.strip().splitlines() or [''])[-1]}")
    at_exit = [block for block, caller in calls if caller == "_dl_call_fini"]
    assert at_exit == ["0"], (calls, done.stdout[-2000:])
    assert "exited normally" in done.stdout, done.stdout[-2000:]


def _bad_cases(tmp_path: Path, fmu: Path):
    """(what, extra arguments, message fragment, environment) for each way the FMU path fails."""
    text = MAP.read_text()

    made = []

    def map_with(old: str, new: str) -> Path:
        made.append(new)
        path = tmp_path / f"map-{len(made)}.toml"
        assert old in text
        path.write_text(text.replace(old, new))
        return path

    corrupt = tmp_path / "corrupt.fmu"
    corrupt.write_bytes(b"PK\x03\x04 this is not a zip archive")
    foreign = rewritten(fmu, tmp_path / "foreign.fmu",
                        lambda n, d: (n.replace("binaries/linux64/", "binaries/win64/"), d))
    def declare_pascal(name, data):   # FMI 2: <ScalarVariable name="p_cond" ...><Real unit="Pa"/>
        if name != "modelDescription.xml":
            return name, data
        head, tail = data.split(b'name="p_cond"', 1)
        return name, head + b'name="p_cond"' + tail.replace(b"<Real/>", b'<Real unit="Pa"/>', 1)
    pascal = rewritten(fmu, tmp_path / "units.fmu", declare_pascal)
    broken = rewritten(fmu, tmp_path / "broken.fmu",
                       lambda n, d: (n, b"\x7fELF not really" if n.startswith("binaries/") and n.endswith(".so") else d))
    return [
        ("misnamed variable", ["--plant-map", str(map_with('"p_cond"', '"p_condenser"'))], "no variable 'p_condenser'", {}),
        ("wrong causality", ["--plant-map", str(map_with('{ variable = "T_evap_air_out_sensed"',
                                                         '{ variable = "fan_command"'))],
         "causality 'input'; expected 'output'", {}),
        ("unit mismatch in the map", ["--plant-map", str(map_with('"p_cond", unit = "bar"', '"p_cond", unit = "psi"'))],
         "takes one of 'kPa'", {}),
        ("unit mismatch with the FMU", ["--plant", f"fmu:{pascal}"], "unit mismatch: the FMU declares 'Pa'", {}),
        ("corrupt FMU", ["--plant", f"fmu:{corrupt}"], "not a readable FMU", {}),
        ("foreign platform", ["--plant", f"fmu:{foreign}"], "no binary for this platform", {}),
        ("missing map entry", ["--plant-map", str(map_with('refrigerant_flow = { variable = "m_dot_ref_engaged", unit = "kg/s" }', ''))],
         "key 'refrigerant_flow' is missing", {}),
        ("doStep fails", [], "fmi2DoStep failed at t = 5 s", {"ACSTUDY_TEST_FMU_FAIL_AT_S": "5.5"}),
        ("unloadable binary", ["--plant", f"fmu:{broken}"], "cannot be loaded", {}),
        ("unit not a string", ["--plant-map", str(map_with('"p_cond", unit = "bar"', '"p_cond", unit = ["bar"]'))],
         "takes one of 'kPa'", {}),
        ("one variable for two inputs", ["--plant-map", str(map_with('{ variable = "ags_command"', '{ variable = "fan_command"'))],
         "both map FMU variable 'fan_command'", {}),
        ("sum of temperatures", ["--plant-map", str(map_with('{ variable = "T_cond_air_in", unit = "degC" }',
                                                             '{ sum = ["T_cond_air_in", "T_evap_air_in"], unit = "degC" }'))],
         "a sum of them means nothing", {}),
    ]


def test_each_bad_fmu_or_map_exits_2_with_one_line_and_writes_nothing(tmp_path, bundled_fmu, monkeypatch):
    cfg = short_config(tmp_path, 30)
    for what, extra, fragment, env in _bad_cases(tmp_path, bundled_fmu):
        for key, value in env.items():
            monkeypatch.setenv(key, value)
        out = tmp_path / f"out-{what.replace(' ', '-')}"
        args = ["simulate", "--config", str(cfg), "--out", str(out), "--plant", f"fmu:{bundled_fmu}",
                "--plant-map", str(MAP)]
        # a later --plant / --plant-map replaces the default one
        result = runner.invoke(app, args + extra)
        for key in env:
            monkeypatch.delenv(key)
        assert result.exit_code == 2 and fragment in result.output, (what, result.output)
        assert len(result.output.strip().splitlines()) == 1, (what, result.output)
        assert not any(out.iterdir()) if out.exists() else True, what
    # load-time errors stop a study before it writes anything
    study_out = tmp_path / "study"
    result = runner.invoke(app, ["study", "--config", str(cfg), "--out", str(study_out),
                                 "--plant", f"fmu:{tmp_path / 'corrupt.fmu'}", "--plant-map", str(MAP)])
    assert result.exit_code == 2 and not study_out.exists(), result.output


@pytest.mark.fmu
def test_a_failing_fmu_is_a_failed_task_row_not_a_dead_study(tmp_path, bundled_fmu, monkeypatch, fresh_workers):
    fmu = sampled_study(tmp_path, bundled_fmu, n_samples=2)
    monkeypatch.setenv("ACSTUDY_TEST_FMU_FAIL_AT_S", "10.5")
    result = runner.invoke(app, ["run", "--workers", "1", *fmu])
    assert result.exit_code == 1, result.output  # failed tasks: exit 1, every row written
    rows = pd.read_parquet(tmp_path / "s" / "results.parquet")
    assert (rows.status == "failed").all() and rows.error.str.contains("fmi2DoStep failed at t = 10 s").all()


@pytest.mark.multiprocess
@pytest.mark.fmu
def test_an_fmu_that_kills_its_worker_process_is_a_failed_row_not_a_dead_study(tmp_path, bundled_fmu, monkeypatch,
                                                                              fresh_workers):
    """The FMU's process dies mid-run (as on a segmentation fault in its binary): each unfinished
    task is run again in a process of its own, and the ones whose process dies are failed rows."""
    fmu = sampled_study(tmp_path, bundled_fmu)
    monkeypatch.setenv("ACSTUDY_TEST_FMU_CRASH_AT_S", "10.5")
    result = runner.invoke(app, ["run", "--workers", "2", *fmu])
    assert result.exit_code == 1, result.output
    rows = pd.read_parquet(tmp_path / "s" / "results.parquet")
    assert len(rows) == 2 and (rows.status == "failed").all()
    assert rows.error.str.contains("the process running this task died").all()


@pytest.mark.multiprocess
@pytest.mark.fmu
def test_a_dask_worker_killed_by_the_fmu_ends_in_failed_rows_not_a_traceback(tmp_path, bundled_fmu, monkeypatch,
                                                                             fresh_workers):
    """Dask gives up on a job whose worker keeps dying (KilledWorker): the study runs the unfinished
    tasks here, each in a process of its own, and records the crashing ones as failed rows."""
    distributed = pytest.importorskip("distributed")
    fmu = sampled_study(tmp_path, bundled_fmu)
    monkeypatch.setenv("ACSTUDY_TEST_FMU_CRASH_AT_S", "10.5")
    monkeypatch.setenv("DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES", "0")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        result = runner.invoke(app, ["run", "--backend", "dask", "--scheduler", cluster.scheduler_address, *fmu])
    assert result.exit_code == 1, result.output
    rows = pd.read_parquet(tmp_path / "s" / "results.parquet")
    assert len(rows) == 2 and rows.error.str.contains("the process running this task died").all()


def test_the_setpoint_peer_refuses_a_map_without_the_setpoint_input(tmp_path, bundled_fmu):
    reduced = tmp_path / "nosetpoint.toml"
    reduced.write_text(MAP.read_text().replace('setpoint_offset = { variable = "setpoint_offset", unit = "K" }', ""))
    args = ["simulate", "--controller", "setpoint", "--plant", f"fmu:{bundled_fmu}", "--plant-map", str(reduced)]
    refused = runner.invoke(app, args)
    assert refused.exit_code == 2 and "maps no [inputs] setpoint_offset" in refused.output, refused.output


@pytest.mark.subprocess
@pytest.mark.fmu
def test_fmu_failures_deep_in_a_command_are_one_line_exit_2(tmp_path, bundled_fmu):
    """The console entry point reports what a command does not catch itself (here an FMU whose
    doStep fails inside mismatch's baseline run) in one line."""
    import os
    env = {**os.environ, "ACSTUDY_TEST_FMU_FAIL_AT_S": "5.5"}
    done = subprocess.run([sys.executable, "-m", "study", "mismatch", "--plant", f"fmu:{bundled_fmu}",
                           "--plant-map", str(MAP)], capture_output=True, text=True, env=env)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and "fmi2DoStep failed" in done.stderr


def test_a_map_with_a_wrong_unit_is_refused_at_the_first_steps(tmp_path, bundled_fmu):
    """A map that says kPa for an output in bar, or K for one in degC, ran and reported nonsense
    with exit 0. The first communication points are checked against physical ranges
    (plant/fmu.py, PLAUSIBLE): one line naming the signal, the unit and the value read, exit 2,
    nothing written; the right map runs."""
    import re
    text = MAP.read_text()
    cfg = short_config(tmp_path, 20)
    cases = [  # (map entry, wrong unit, the table and signal named, the variable, the range the value read is in)
        ('"p_cond", unit = "bar"', "kPa", "[measurements] condenser_pressure", "p_cond", (0.0, 50.0)),
        ('"T_evap_air_out_sensed", unit = "degC"', "K", "[measurements] evaporator_air_out",
         "T_evap_air_out_sensed", (0.0, 233.15)),
        ('"T_evap_air_out", unit = "K"', "degC", "[signals] evaporator_air_out_true", "T_evap_air_out",
         (85.0, 1000.0)),
    ]
    for i, (entry, unit, where, variable, (lo, hi)) in enumerate(cases):
        assert entry in text
        wrong = tmp_path / f"wrong-{i}.toml"
        wrong.write_text(text.replace(entry, entry.split(", unit =")[0] + f', unit = "{unit}"'))
        out = tmp_path / f"out-{i}"
        result = runner.invoke(app, ["simulate", "--config", str(cfg), "--out", str(out),
                                     "--plant", f"fmu:{bundled_fmu}", "--plant-map", str(wrong)])
        assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1, (unit, result.output)
        read = re.search(rf"{re.escape(where)}: FMU variable '{variable}' read (\S+) '{unit}' at t = \d+ s",
                         result.output)
        assert read is not None and lo < float(read.group(1)) < hi, result.output
        assert not out.exists(), unit
    right = runner.invoke(app, ["simulate", "--config", str(cfg), "--plant", f"fmu:{bundled_fmu}", "--plant-map", str(MAP)])
    assert right.exit_code == 0, right.output


def test_an_slmpc_refuses_a_map_without_theta(tmp_path, bundled_fmu):
    text = MAP.read_text().replace('condenser_inlet_enthalpy = { variable = "h_cond_in", unit = "kJ/kg" }',
                                   'condenser_inlet_enthalpy = "unavailable"')
    reduced = tmp_path / "reduced.toml"
    reduced.write_text(text)
    fmu = ["--plant", f"fmu:{bundled_fmu}", "--plant-map", str(reduced), "--config", str(short_config(tmp_path, 20))]
    refused = runner.invoke(app, ["simulate", "--controller", "full", *fmu])
    assert refused.exit_code == 2 and "needs the measurement 'condenser_inlet_enthalpy'" in refused.output
    for command in ("identify", "mismatch"):   # both fit or score the MPC's model on theta
        result = runner.invoke(app, [command, *fmu])
        assert result.exit_code == 2 and "declares 'condenser_inlet_enthalpy' unavailable" in result.output, result.output
    assert runner.invoke(app, ["simulate", "--controller", "thermostat", *fmu]).exit_code == 0


def test_plant_map_and_bench_drive_the_fmu(bundled_fmu):
    fmu = ["--plant", f"fmu:{bundled_fmu}", "--plant-map", str(MAP)]
    steady = runner.invoke(app, ["plant-map", "--speeds", "10", "--fans", "0.5", "--ags", "1", *fmu])
    assert steady.exit_code == 0 and len(steady.output.strip().splitlines()) == 2, steady.output
    bench = runner.invoke(app, ["bench", "--cases", "baseline", "--repeats", "1", *fmu])
    assert bench.exit_code == 0 and "median" in bench.output, bench.output


@pytest.mark.fit
@pytest.mark.fmu
def test_identify_excites_and_fits_on_the_fmu(tmp_path, bundled_fmu):
    result = runner.invoke(app, ["identify", "--plant", f"fmu:{bundled_fmu}", "--plant-map", str(MAP),
                                 "--evaluations", "1", "--output", str(tmp_path / "id")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "id" / "external.toml").is_file() and "below persistence" in result.output


def test_plant_options_are_checked_before_anything_runs(tmp_path):
    cases = [(["simulate", "--plant", "gt:model"], "expected fmu:PATH.fmu"),
             (["simulate", "--plant", f"fmu:{tmp_path / 'none.fmu'}", "--plant-map", str(MAP)], "no such file"),
             (["simulate", "--plant-map", str(MAP)], "applies only with --plant"),
             (["oracle", "--plant", "fmu:x.fmu"], "oracle needs the bundled plant"),
             (["table1", "--plant", "fmu:x.fmu"], "table1 needs the bundled plant"),
             (["oracle", "--plant-map", str(MAP)], "oracle needs the bundled plant")]
    presets = tmp_path / "presets"
    presets.mkdir()
    (presets / "study.toml").write_text('presets = ["external", "mechanical"]\n')
    cases.append((["study", "--config", str(presets), "--out", str(tmp_path / "two"), "--plant",
                   f"fmu:{tmp_path / 'x.fmu'}", "--plant-map", str(MAP)], "an FMU is one vehicle"))
    (tmp_path / "x.fmu").write_bytes(b"")
    for args, fragment in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and fragment in result.output, (args, result.output)
    assert not (tmp_path / "two").exists()
