"""The study pipeline: sampling, parallel and distributed runs, resume after SIGKILL, bad input."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from study.cli import app
from study.config import load_config
from study.settings import Sampling, WeightRange
from pareto_oracle import hypervolume_3d, non_dominated
from study.batch.run import run_study
from study.batch.sampling import SAMPLED_WEIGHTS, WEIGHTS, draw_samples
from study.batch.store import StudyStore
from cli_helpers import snapshot

runner = CliRunner()
METRIC_COLUMNS = ["rmse_c", "energy_total_kj", "energy_compressor_kj", "energy_fan_kj", "energy_drag_kj",
                  "clutch_changes", "clutch_changes_per_min", "qp_failures", "slack_steps",
                  "min_condenser_pressure_kpa", "max_evaporator_pressure_kpa", "status", "config_hash"]


def small_config(tmp_path, n_samples=3, run_length=60, extra_study="",
                 scenarios=("clutch-only", "full")):
    cfg = tmp_path / "cfg"
    cfg.mkdir(exist_ok=True)
    listed = ", ".join(f'"{s}"' for s in scenarios)
    held_out = "" if "held_out_cycles" in extra_study else "held_out_cycles = []\n"
    (cfg / "study.toml").write_text(f'name = "t"\nscenarios = [{listed}]\n{held_out}{extra_study}\n'
                                    f'[sampling]\nn_samples = {n_samples}\n')
    (cfg / "plant.toml").write_text(f"[simulation]\nrun_length_s = {run_length}\n")
    return cfg


def test_lhs_is_stratified_and_seeded():
    s = Sampling(n_samples=50, seed=3)
    a, b = draw_samples(s), draw_samples(s)
    pd.testing.assert_frame_equal(a, b)
    for w in SAMPLED_WEIGHTS:  # one point per stratum in every dimension
        strata = np.floor(a[f"unit_{w}"] * 50).astype(int)
        assert sorted(strata) == list(range(50))
    for w in SAMPLED_WEIGHTS:   # within the configured range, log-spaced where the range is log-sampled
        r = getattr(s, w)
        assert a[w].between(r.low, r.high).all()
        expected = (np.exp(np.log(r.low) + a[f"unit_{w}"] * np.log(r.high / r.low)) if r.scale == "log"
                    else r.low + a[f"unit_{w}"] * (r.high - r.low))
        np.testing.assert_allclose(a[w], expected, rtol=1e-12)
    assert not draw_samples(Sampling(n_samples=50, seed=4)).equals(a)
    log = draw_samples(Sampling(n_samples=50, seed=3, k_dpic=WeightRange(1.0, 1000.0, "log")))
    np.testing.assert_allclose(np.log10(log.k_dpic), 3 * log.unit_k_dpic)


def test_the_paper_weights_are_one_draw_and_the_setpoint_weight_a_column_of_its_own():
    """The paper's three weights are the 3-D Latin Hypercube of the seed, whatever else is drawn;
    full-setpoint's k_dsetpoint is not a copy or a permutation of any of them."""
    from scipy.stats import qmc
    s = Sampling(n_samples=40, seed=11)
    frame = draw_samples(s)
    unit = qmc.LatinHypercube(d=3, rng=np.random.default_rng(11)).random(40)
    for j, w in enumerate(WEIGHTS):
        np.testing.assert_array_equal(frame[f"unit_{w}"], unit[:, j])
    own = frame["unit_k_dsetpoint"].to_numpy()
    for w in WEIGHTS:
        assert abs(np.corrcoef(own, frame[f"unit_{w}"])[0, 1]) < 0.5
        assert not np.array_equal(np.sort(own), np.sort(frame[f"unit_{w}"]))


@pytest.mark.multiprocess
def test_workers_1_and_2_give_identical_rows(tmp_path):
    config = load_config(small_config(tmp_path))
    rows = []
    for workers in (1, 2):
        store = StudyStore(tmp_path / f"w{workers}")
        store.bind(config)
        store.write_samples(draw_samples(config.study.sampling, config.study.sampled_weights()))
        out = run_study(config, store, workers=workers, stream=open(os.devnull, "w"))
        rows.append(out.sort_values("task_id").reset_index(drop=True))
    assert len(rows[0]) == 1 + 2 * 3
    pd.testing.assert_frame_equal(rows[0][["task_id"] + METRIC_COLUMNS], rows[1][["task_id"] + METRIC_COLUMNS])
    # The trajectories form one Parquet dataset, partitioned by scenario.
    ts = pd.read_parquet(tmp_path / "w2" / "timeseries")
    assert set(ts.scenario.astype(str)) == {"baseline", "clutch-only", "full"}
    assert len(ts) == 7 * 60


@pytest.mark.subprocess
def test_killed_study_resumes_with_every_task_exactly_once(tmp_path):
    cfg = small_config(tmp_path, n_samples=8, run_length=596)
    out = tmp_path / "killed"
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    proc = subprocess.Popen([sys.executable, "-m", "study", "run", "--config", str(cfg), "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if len(list((out / "tasks").glob("*.parquet"))) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = {p.stem for p in (out / "tasks").glob("*.parquet")}
    assert 3 <= len(partial) < 17, "the kill should land mid-run"
    before = {p.name: p.stat().st_mtime_ns for p in (out / "tasks").glob("*.parquet")}
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    files = list((out / "tasks").glob("*.parquet"))
    rows = pd.read_parquet(out / "results.parquet")
    assert len(files) == 17 and rows.task_id.is_unique and len(rows) == 17
    for name, mtime in before.items():  # finished tasks were not redone
        assert (out / "tasks" / name).stat().st_mtime_ns == mtime
    assert not list(out.rglob(".*.tmp"))
    log = StudyStore(out).run_log.read()  # the killed run never finished; the resume ran the rest
    assert len(log) == 1 and log[0]["tasks_run"] == 17 - len(partial)


@pytest.mark.multiprocess
def test_small_study_runs_on_a_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    cfg = small_config(tmp_path, n_samples=2, run_length=40)
    out = tmp_path / "dask"
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--backend", "dask",
                                     "--scheduler", cluster.scheduler_address])
    assert result.exit_code == 0, result.output
    rows = pd.read_parquet(out / "results.parquet")
    assert len(rows) == 5 and (rows.status == "ok").all()


@pytest.mark.waits
def test_unreachable_scheduler_fails_fast(tmp_path):
    cfg = small_config(tmp_path, n_samples=1, run_length=20)
    out = tmp_path / "nodask"
    runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)])
    started = time.time()
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--backend", "dask",
                                 "--scheduler", "tcp://127.0.0.1:9"])
    assert result.exit_code == 2 and "cannot reach the Dask scheduler" in result.output
    assert time.time() - started < 30
    assert not (out / "tasks").exists()


def run_with_failures(out: Path):
    """Sample and run a 5-task study (2 samples, 30 s) in ``out`` in this process, which must
    end with exit code 1 (a task failed); its result rows."""
    cfg = small_config(out.parent, n_samples=2, run_length=30)
    runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)])
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out), "--workers", "1"])
    assert result.exit_code == 1, result.output
    return pd.read_parquet(out / "results.parquet")


def test_a_failing_task_is_recorded_and_the_study_goes_on(tmp_path, monkeypatch):
    import study.batch.run as run_module
    real = run_module.run_one

    def flaky(config, controller, clutch="relaxed", parameters=None, preset=None):
        if controller == "full":
            raise RuntimeError("synthetic plant failure")
        return real(config, controller, clutch, parameters, preset)

    monkeypatch.setattr(run_module, "run_one", flaky)
    rows = run_with_failures(tmp_path / "flaky")
    failed = rows[rows.status == "failed"]
    assert len(failed) == 2 and failed.error.str.contains("synthetic plant failure").all()
    assert (rows[rows.status == "ok"].scenario != "full").all() and len(rows) == 5


def test_a_task_whose_files_cannot_be_encoded_is_a_failed_row_not_a_lost_batch(tmp_path, monkeypatch):
    """The worker encodes each task's files (study.batch.files.encode_task); if a run's
    trajectory cannot be encoded, that task is a failed row without a trajectory and the
    others of its batch are written."""
    import study.batch.run as run_module
    real = run_module.encode_task

    def trajectory_refused(row, trajectory):
        if trajectory is not None and row["scenario"] == "full":
            raise ValueError("synthetic encoding failure")
        return real(row, trajectory)

    monkeypatch.setattr(run_module, "encode_task", trajectory_refused)
    rows = run_with_failures(tmp_path / "unencodable")
    failed = rows[rows.status == "failed"]
    assert len(rows) == 5 and sorted(failed.scenario) == ["full", "full"]
    assert failed.error.str.contains("ValueError encoding its files: synthetic encoding failure").all()
    assert (failed.timeseries_sha256 == "").all() and (rows[rows.status == "ok"].timeseries_sha256 != "").all()


@pytest.fixture(scope="session")
def built_study(tmp_path_factory):
    """A finished 5-task study (baseline + 2 samples of clutch-only and full, 30 s each), run once."""
    base = tmp_path_factory.mktemp("finished-study")
    cfg = small_config(base, n_samples=2, run_length=30)
    out = base / "done"
    assert runner.invoke(app, ["sample", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    assert runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    return cfg, out


@pytest.fixture
def finished_study(built_study, tmp_path):
    """This test's own copy of the built study and its configuration (tests change both)."""
    cfg, out = built_study
    return Path(shutil.copytree(cfg, tmp_path / cfg.name)), Path(shutil.copytree(out, tmp_path / out.name))


def test_mismatched_configuration_is_refused_and_results_untouched(tmp_path, finished_study):
    cfg, out = finished_study
    before = snapshot(out)
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 31\n")
    for command in ("run", "sample"):
        result = runner.invoke(app, [command, "--config", str(cfg), "--out", str(out)])
        assert result.exit_code == 2 and "refusing to mix" in result.output
    assert snapshot(out) == before


def test_corrupt_or_missing_samples_are_refused(tmp_path, finished_study):
    cfg, out = finished_study
    (out / "samples.parquet").write_bytes(b"not parquet at all")
    before = snapshot(out)
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 2 and "corrupt samples file" in result.output
    assert snapshot(out) == before
    fresh = tmp_path / "fresh"
    result = runner.invoke(app, ["run", "--config", str(cfg), "--out", str(fresh)])
    assert result.exit_code == 2 and "run 'acstudy sample' first" in result.output


@pytest.mark.parametrize("study_toml, fragment", [
    ('[sampling.k_w]\nlow = 60.0\nhigh = 10.0\n', "high > low"),
    ('[sampling]\nn_samples = 0\n', "sampling.n_samples"),
    ('scenarios = ["clutch-only", "warp"]\n', "scenarios[1]"),
])
def test_bad_study_configuration_exits_2(tmp_path, study_toml, fragment):
    cfg = tmp_path / "bad"
    cfg.mkdir()
    (cfg / "study.toml").write_text(study_toml)
    for command in ("sample", "run", "study"):
        result = runner.invoke(app, [command, "--config", str(cfg), "--out", str(tmp_path / "o")])
        assert result.exit_code == 2 and fragment in result.output
    assert not (tmp_path / "o").exists()


def test_unwritable_output_directory(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    result = runner.invoke(app, ["sample", "--out", str(blocker / "study")])
    assert result.exit_code == 2 and "not writable" in result.output


def test_pareto_front_and_hypervolume():
    pts = np.array([[1, 5, 1], [2, 2, 2], [3, 1, 3], [3, 3, 3], [1, 5, 1.5]], dtype=float)
    assert list(non_dominated(pts)) == [True, True, True, False, False]
    assert hypervolume_3d(np.array([[1.0, 1.0, 1.0]]), [2, 2, 2]) == pytest.approx(1.0)
    assert hypervolume_3d(np.array([[0, 0, 1.0], [1, 1, 0]]), [2, 2, 2]) == pytest.approx(5.0)
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 1, (40, 3))
    probe = rng.uniform(0, 1, (100000, 3))
    covered = np.zeros(len(probe), dtype=bool)
    for p in cloud:
        covered |= np.all(probe >= p, axis=1)
    assert hypervolume_3d(cloud, [1, 1, 1]) == pytest.approx(covered.mean(), abs=0.01)


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (.ci/run installs it from Debian)")
def test_report_renders_in_headless_chromium(tmp_path, finished_study):
    cfg, out = finished_study
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "table2" in result.output and (out / "table2.csv").exists()
    html = (out / "report.html").read_text()
    assert '<script src="http' not in html  # opens offline
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'chromium'}", "--enable-logging=stderr", "--v=0",
             "--virtual-time-budget=20000", "--dump-dom", (out / "report.html").as_uri()]
    done = subprocess.run([CHROMIUM, *flags], capture_output=True, text=True, timeout=120)
    dom = done.stdout
    assert dom.count('class="plot-container plotly"') >= 6   # Figure 4 (4 views) + 2 POI figures
    assert dom.count('class="main-svg"') >= 6
    console = [line for line in done.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not [line for line in console if "rror" in line or "Uncaught" in line], console


def test_plan_covers_every_sample_scenario_and_clutch_treatment(tmp_path):
    from study.batch.run import plan_tasks
    cfg = small_config(tmp_path, n_samples=4, extra_study='clutch_treatments = ["relaxed", "exact"]')
    config = load_config(cfg)
    tasks = plan_tasks(config, draw_samples(config.study.sampling))
    assert len(tasks) == 1 + 2 * 2 * 4 and len({t.task_id for t in tasks}) == len(tasks)
    assert {(t.scenario, t.clutch) for t in tasks[1:]} == {(s, c) for s in ("clutch-only", "full")
                                                          for c in ("relaxed", "exact")}
    assert tasks[0].scenario == "baseline" and tasks[0].task_id == "external.baseline"


@pytest.mark.parametrize("n_tasks, workers, size", [(980, 2, 8), (17, 2, 2), (3, 2, 1), (0, 2, 1)])
def test_workers_get_tasks_in_batches_that_cover_each_task_once(n_tasks, workers, size):
    from study.batch.run import TASKS_PER_BATCH, batches
    tasks = list(range(n_tasks))
    chunks = batches(tasks, workers)
    assert [t for chunk in chunks for t in chunk] == tasks
    assert all(len(c) == size for c in chunks[:-1]) and size <= TASKS_PER_BATCH


def test_workers_start_one_slmpc_batch_beside_the_peers_and_end_on_short_tasks():
    """Execution order: one batch of SLMPC tasks first, of every scenario (a cold cache compiles
    the controller there while the other worker runs peers; the ETA learns each one's cost), the
    peers' last two batches a worker at the end, every task once; the plan's order is not changed."""
    from study.batch.run import batches, execution_order, plan_tasks
    config = load_config(None)
    tasks = plan_tasks(config, draw_samples(config.study.sampling, config.study.sampled_weights()))
    order = execution_order(tasks, 2)
    assert sorted(t.task_id for t in order) == sorted(t.task_id for t in tasks)
    first, *_ = chunks = batches(order, 2)
    is_mpc = {"clutch-only", "full", "full-setpoint"}
    assert len(first) == 8 and all(t.scenario in is_mpc for t in first)
    assert {t.scenario for t in first} == is_mpc                            # the scenarios in turn
    assert not any(t.scenario in is_mpc for t in order[8:8 + 100])          # then the peers
    assert not any(t.scenario in is_mpc for chunk in chunks[-4:] for t in chunk)
    assert [t.task_id for t in tasks][0] == "external.baseline"             # the plan as it was
    assert execution_order([], 2) == [] and execution_order(tasks[:1], 2) == tasks[:1]


@pytest.mark.parametrize("option", [["--cycle", "udds"], ["--cycle", "CSV"], ["--preset", "mechanical"]])
def test_resume_with_another_cycle_or_preset_is_refused_and_files_untouched(tmp_path, finished_study, option):
    cfg, out = finished_study
    if option[1] == "CSV":
        csv = tmp_path / "mine.csv"
        csv.write_text("time_s,speed_mps\n0,0\n100,10\n")
        option = ["--cycle", str(csv)]
    before = snapshot(out)
    for command in ("run", "sample", "study"):
        result = runner.invoke(app, [command, "--config", str(cfg), "--out", str(out), *option])
        assert result.exit_code == 2 and "refusing to mix" in result.output, result.output
        assert len(result.output.strip().splitlines()) == 1
    assert snapshot(out) == before


@pytest.mark.multiprocess
@pytest.mark.report
def test_peer_scenarios_run_and_report_beside_the_slmpc(tmp_path):
    extra = "[peers.thermostat]\nupper_band_k = [0.5, 1.0]\nlower_band_k = [0.0]\n[peers.setpoint]\npoints_count = 3\noffset_max_k = 2.0\n"
    cfg = small_config(tmp_path, n_samples=2, run_length=90,
                       scenarios=("clutch-only", "full", "thermostat", "setpoint"))
    (cfg / "study.toml").write_text((cfg / "study.toml").read_text().replace("[sampling]", extra + "[sampling]"))
    out = tmp_path / "peers"
    result = runner.invoke(app, ["study", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    rows = pd.read_parquet(out / "results.parquet")
    assert set(rows.scenario) == {"baseline", "clutch-only", "full", "thermostat", "setpoint"}
    assert len(rows) == 1 + 2 * 2 + 2 + 3 and (rows.status == "ok").all()
    assert rows.cycle.eq("SC03").all() and rows.cycle_sha256.nunique() == 1
    peers = rows[rows.scenario == "thermostat"]
    assert set(peers.upper_band_k) == {0.5, 1.0} and peers.k_w.isna().all()
    table = pd.read_csv(out / "equal_comfort.csv")
    assert {"thermostat", "setpoint", "clutch-only", "full", "baseline"} <= set(table.family)
    assert "Lowest energy within the whole-cycle RMSE budget" in result.output


def test_bad_peer_and_cycle_options_exit_2(tmp_path):
    bad_band = tmp_path / "band"
    bad_band.mkdir()
    (bad_band / "study.toml").write_text("[peers.thermostat]\nupper_band_k = [-1.0]\n")
    cases = [(["simulate", "--cycle", "nowhere"], "neither a bundled cycle"),
             (["simulate", "--preset", "turbo"], "unknown plant preset"),
             (["simulate", "--controller", "thermostat", "--lower-band", "-0.5"], "--lower-band = -0.5"),
             (["simulate", "--controller", "baseline", "--upper-band", "1"], "does not apply"),
             (["simulate", "--controller", "full", "--k-dsetpoint", "100"], "--k-dsetpoint does not apply"),
             (["simulate", "--controller", "full-setpoint", "--k-dsetpoint", "-1"], "--k-dsetpoint"),
             (["run", "--config", str(bad_band), "--out", str(tmp_path / "x")], "peers.thermostat.upper_band_k[0]")]
    long_cfg = tmp_path / "long"
    long_cfg.mkdir()
    (long_cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 700\n")
    cases.append((["simulate", "--config", str(long_cfg)], "runs past the end of cycle SC03"))
    for args, fragment in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and fragment in result.output, (args, result.output)
        assert len(result.output.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


#: Injected into a copy of a page: records script errors from the start, then once the plots have
#: drawn writes what the layout check needs into <pre id="layout"> as JSON, for --dump-dom.
ERROR_PROBE = """<script>window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message)));
const __consoleError = console.error;
console.error = (...args) => { window.__errors.push(args.join(' ')); __consoleError(...args); };</script>"""
LAYOUT_PROBE = """<script>window.addEventListener('load', () => setTimeout(() => {
  const box = el => { const r = el.getBoundingClientRect(); return [r.left, r.right, r.top, r.bottom]; };
  const hit = (a, b) => a[0] < b[1] && b[0] < a[1] && a[2] < b[3] && b[2] < a[3];
  const out = {width: window.innerWidth, scroll_width: document.documentElement.scrollWidth,
               scroll_height: document.documentElement.scrollHeight,
               plots: [...document.querySelectorAll('.plot-container')].map(box),
               tables: [...document.querySelectorAll('table')].map(box), overlaps: [], errors: window.__errors};
  document.querySelectorAll('.js-plotly-plot').forEach(plot => {
    const legend = plot.querySelector('g.legend');
    if (!legend) return;
    plot.querySelectorAll('g.annotation').forEach(title => {
      if (hit(box(legend), box(title))) out.overlaps.push(title.textContent);
    });
  });
  const pre = document.createElement('pre');
  pre.id = 'layout';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
}, 1000));</script>"""


def measure_layout(page: Path, width: int, height: int, profile: Path) -> dict:
    """Open a probed copy of ``page`` (beside it, so relative assets load) at width x height."""
    import html
    import json
    import re
    probed = page.with_name(f".layout-{page.name}")
    text = page.read_text()
    probed.write_text(text.replace("<head>", "<head>" + ERROR_PROBE, 1).replace("</body>", LAYOUT_PROBE + "</body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--virtual-time-budget=20000", f"--window-size={width},{height}",
             "--dump-dom", probed.as_uri()]
    done = subprocess.run([CHROMIUM, *flags], capture_output=True, text=True, timeout=120)
    probed.unlink()
    found = re.search(r'<pre id="layout">(.*?)</pre>', done.stdout, re.S)
    assert found, f"{page.name} at {width} px: the layout probe did not run\n{done.stderr[-2000:]}"
    return json.loads(html.unescape(found.group(1)))


@pytest.mark.browser
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (.ci/run installs it from Debian)")
def test_report_fits_1280_and_1920_px_without_console_errors(tmp_path, finished_study):
    cfg, out = finished_study
    assert runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    for page in ("report.html", "figure4.html"):
        for width, height in ((1280, 800), (1920, 1080)):
            layout = measure_layout(out / page, width, height, tmp_path / "chromium")
            where = f"{page} at {width}x{height}"
            assert layout["errors"] == [], where
            assert layout["scroll_width"] <= layout["width"], f"{where}: the page scrolls sideways"
            assert len(layout["plots"]) >= 4, where
            for left, right, *_ in layout["plots"] + layout["tables"]:
                assert 0 <= left and right <= layout["width"], f"{where}: a plot or table runs off the page"
            assert layout["overlaps"] == [], f"{where}: a legend covers a subplot title"
            if page == "report.html":  # the README's screenshot command captures the whole page
                assert layout["scroll_height"] <= readme_screenshot_height(), (where, layout["scroll_height"])


def readme_screenshot_height() -> int:
    import re
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    return int(re.search(r"--window-size=1280,(\d+) --screenshot=report.png", readme).group(1))


def test_report_loads_plotly_once_from_a_file_beside_it_and_heads_tables_for_people(finished_study):
    import re
    cfg, out = finished_study
    assert runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    script = "<script src='plotly.min.js'></script>"
    for page in ("report.html", "figure4.html"):
        text = (out / page).read_text()
        assert text.count(script) == 1 and "plotly.js v" not in text  # not embedded
        assert len(text.encode()) < 2_000_000
    assert "plotly.js v" in (out / "plotly.min.js").read_text()[:500]
    machine_names = set()
    for csv in out.glob("*.csv"):
        machine_names |= set(pd.read_csv(csv).columns)
    assert {"rmse_c", "energy_total_kj", "task_id"} <= machine_names  # CSVs stay machine-readable
    headers = re.findall(r"<th>(.*?)</th>", (out / "report.html").read_text())
    assert headers and not [h for h in headers if ("_" in h and h in machine_names) or re.search(r"[a-z]+_[a-z]+_", h)]


def test_first_eta_ignores_worker_start_up():
    import io
    from study.batch.progress import Progress
    now = [0.0]
    progress = Progress(100, 0, io.StringIO(), clock=lambda: now[0])
    now[0] = 30.0                                    # a slow first task: worker start-up
    progress.update(True)
    assert progress.eta_s(30.0) == float("inf")      # one task says nothing about the rate
    for k in range(1, 5):                            # then 0.2 s a task
        now[0] = 30.0 + 0.2 * k
        progress.update(True)
    assert progress.eta_s(now[0]) == pytest.approx(95 * 0.2, rel=1e-9)


def test_the_eta_prices_each_remaining_task_at_its_familys_median_time():
    """Peers run ~10 times faster than an SLMPC: with the kinds known, the ETA waits until every
    kind still to run has a finished task, then counts each at its kind's median (robust to a
    first task that compiled), scaled by the measured throughput."""
    import io
    from study.batch.progress import Progress
    now = [0.0]
    progress = Progress(24, 0, io.StringIO(), clock=lambda: now[0])
    progress.expect(["full"] * 10 + ["thermostat"] * 10)   # 4 more (a later generation) not yet expected
    for k in range(5):                                      # peers first, 0.1 s each, one worker
        now[0] = 0.1 * (k + 1)
        progress.update(True, "thermostat", 0.1)
    assert progress.eta_s(now[0]) == float("inf")           # no SLMPC has finished: no ETA
    for k, seconds in enumerate((30.0, 1.0, 1.0, 1.0)):       # the first compiled
        now[0] += seconds
        progress.update(True, "full", seconds)
    median_full = 1.0
    done_units = 4 * 0.1 + 4 * median_full                  # after the first task: 4 peers, 4 SLMPC
    to_go = 6 * median_full + 5 * 0.1 + 4 * done_units / 8
    assert progress.eta_s(now[0]) == pytest.approx(to_go * (now[0] - 0.1) / done_units, rel=1e-12)   # a cluster
    progress.workers = 2                                    # two local workers share what is left
    assert progress.eta_s(now[0]) == pytest.approx(to_go / 2, rel=1e-12)


def test_the_eta_survives_tasks_without_a_time_and_shares_the_last_ones_among_fewer_workers():
    """A crashed worker's row has no time: a kind whose every task crashed leaves the ETA on the
    others (it raised KeyError once that kind had no task left), and with fewer tasks left than
    workers the idle ones do not shorten it."""
    import io
    from study.batch.progress import Progress
    now = [0.0]
    progress = Progress(10, 0, io.StringIO(), clock=lambda: now[0])
    progress.expect(["crashes"] * 5 + ["runs"] * 5, workers=4)
    for _ in range(5):
        now[0] += 0.1
        progress.update(False, "crashes", float("nan"))
    for _ in range(3):
        now[0] += 1.0
        progress.update(True, "runs", 1.0)
    assert progress.eta_s(now[0]) == pytest.approx(2 * 1.0 / 2)   # two left, on two of the four workers
    progress.update(True, "runs", 1.0)
    assert progress.status(now[0]).endswith("s")
    plain = Progress(24, 0, io.StringIO(), clock=lambda: now[0])   # kinds unknown: the plain rate
    plain.first_done_at, plain.done = 0.0, 5
    assert plain.eta_s(2.0) == pytest.approx(19 * 2.0 / 4)


def test_the_eta_prices_a_kind_by_three_times_or_its_group_and_takes_a_resumes_times():
    """One task that compiled the kernels (30 s) must not price its kind: a kind needs three
    times, else its group's (SLMPC or rule-based) three price it; a resume seeds the kept times."""
    import io
    from study.batch.progress import Progress
    now = [0.0]
    progress = Progress(20, 0, io.StringIO(), clock=lambda: now[0])
    progress.expect([("SLMPC", "a")] * 10 + [("SLMPC", "b")] * 10, workers=1)
    for seconds in (30.0, 0.1, 0.1, 0.1):
        now[0] += seconds
        progress.update(True, ("SLMPC", "a"), seconds)
    assert progress.price_s(("SLMPC", "a")) == pytest.approx(0.1)
    assert progress.price_s(("SLMPC", "b")) == pytest.approx(0.1)     # the group's median
    assert progress.eta_s(now[0]) == pytest.approx(16 * 0.1)
    resumed = Progress(10, 5, io.StringIO(), clock=lambda: now[0])
    for _ in range(3):
        resumed.seed(("rule-based", "c"), 0.01)
    resumed.expect([("rule-based", "c")] * 5, workers=2)
    for _ in range(4):
        now[0] += 0.01
        resumed.update(True, ("rule-based", "c"), 0.01)
    assert resumed.eta_s(now[0]) == pytest.approx(0.01)                # one left, one worker busy


def test_version_flag():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.startswith("acstudy ")


@pytest.mark.report
def test_report_names_missing_tasks_and_refuses_another_configuration(tmp_path, finished_study):
    cfg, out = finished_study
    missing = sorted(p.stem for p in (out / "tasks").glob("*full*.parquet"))[:1]
    (out / "tasks" / f"{missing[0]}.parquet").unlink()
    (out / "results.parquet").unlink()
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"partial study: 1 tasks not run ({missing[0]})" in result.output
    assert "Partial study" in (out / "report.html").read_text()
    before = snapshot(out)
    (cfg / "plant.toml").write_text("[simulation]\nrun_length_s = 31\n")
    result = runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)])
    assert result.exit_code == 2 and "refusing to mix" in result.output
    assert snapshot(out) == before


def test_progress_draws_a_rich_bar_on_a_terminal_and_lines_elsewhere():
    import io
    from study.batch.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True
    tty, log = Terminal(), io.StringIO()
    for stream in (tty, log):
        progress = Progress(4, 1, stream)
        for _ in range(3):
            progress.update(True)
        progress.close()
    assert "4/4" in tty.getvalue() and "0 failed" in tty.getvalue()
    assert log.getvalue().strip().splitlines()[-1].startswith("[#") and "4/4 done" in log.getvalue()
    assert "1 done before" in log.getvalue() and "1 done before" in tty.getvalue()   # resumed


@pytest.mark.report
def test_the_two_table_2s_are_named_apart(finished_study):
    """The report's Table 2 picks POIs from the study's samples; the table2 command replays the
    paper's Table 3 weights. Each says which it is."""
    import pandas as pd
    from study.config import ResolvedConfig
    from study.analyses.paper_tables import format_table2
    cfg, out = finished_study
    assert runner.invoke(app, ["report", "--config", str(cfg), "--out", str(out)]).exit_code == 0
    html = (out / "report.html").read_text()
    assert "Table 2 from the study's samples" in html and "replays the paper's Table 3" in html
    empty = pd.DataFrame(columns=["poi", "scenario"])
    assert format_table2(empty, ResolvedConfig()).startswith("The paper's Table 3 weights replayed")


def test_sweep_offers_each_family_its_own_parameters():
    result = runner.invoke(app, ["sweep", "--weight", "k_w", "--values", "1", "--controller", "thermostat"])
    assert result.exit_code == 2
    assert "not a parameter of thermostat; expected upper_band_k, lower_band_k, min_on_s, min_off_s" in result.stderr
    result = runner.invoke(app, ["sweep", "--weight", "k_w", "--values", "1", "--controller", "baseline"])
    assert result.exit_code == 2 and "has no parameters to sweep" in result.stderr


def test_samples_drawn_without_the_setpoint_weight_are_named_as_such_for_full_setpoint(tmp_path):
    from study.batch.files import StudyError
    store = StudyStore(tmp_path / "study")
    store.write_samples(draw_samples(Sampling(n_samples=5, seed=1), WEIGHTS))
    assert len(store.read_samples()) == 5   # enough for clutch-only and full
    with pytest.raises(StudyError) as error:
        store.read_samples(SAMPLED_WEIGHTS)
    assert "['k_dsetpoint']" in str(error.value) and "acstudy sample" in str(error.value)
