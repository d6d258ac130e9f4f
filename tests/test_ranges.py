"""The paper's 4.1 sensitivity assessment: the ranges where each weight still changes the loop."""

import math

import pytest

from plant.configuration import ConfigError
from study.analyses.ranges import RMSE_TOLERANCE, RangeResult, Sweep, _off, assess_ranges, grid, steady_from
from study.cli import app
from study.config import load_config
from tests.cli_helpers import refused, runner


def test_a_series_is_steady_from_the_first_value_every_later_one_stays_near():
    assert steady_from([5.0, 3.0, 1.0, 1.1, 0.95], lambda v: 0.2) == 2
    assert steady_from([5.0, 3.0, 1.0, 2.0], lambda v: 0.2) is None      # the last moves again
    assert steady_from([1.0, 1.0, 1.0], lambda v: 0.0) == 0
    assert grid(1.0)[:3] == [1.0, math.sqrt(10), 10.0] and grid(1.0)[-1] == 1e6


def short_config(tmp_path, seconds=150):
    tmp_path.mkdir(exist_ok=True)
    (tmp_path / "plant.toml").write_text(f"[simulation]\nrun_length_s = {seconds}\n")
    (tmp_path / "study.toml").write_text('scenarios = ["clutch-only"]\n')
    return tmp_path


def test_each_high_end_meets_the_papers_criterion_on_its_own_sweep(tmp_path):
    cfg = load_config(short_config(tmp_path))
    result = assess_ranges(cfg, ["clutch-only"], workers=1)
    by_weight = {s.weight: s for s in result.sweeps}
    tolerance = cfg.study.poi_tolerance_per_min
    for weight, key, tol in (("k_dpic", "clutch_changes_per_min", lambda v: tolerance),
                             ("k_tair", "rmse_c", lambda v: RMSE_TOLERANCE * v)):
        s = by_weight[weight]
        series = [m[key] for m in s.metrics]
        at = s.values.index(s.high)
        if not s.reached_cap:   # from the high end on the metric no longer moves; just below it, it does
            assert all(abs(v - series[at]) <= tol(series[at]) for v in series[at:]), (weight, series)
            if at > 0:
                assert any(abs(v - series[at - 1]) > tol(series[at - 1]) for v in series[at:]), (weight, series)
    s = by_weight["k_w"]
    at = s.values.index(s.high)
    assert not _off(s.metrics[at], cfg)
    if not s.reached_cap:
        assert _off(s.metrics[at + 1], cfg)
    # the held weights are eq. 37's geometric centres, whatever the configuration samples
    assert by_weight["k_w"].held == {"k_dpic": math.sqrt(1000.0), "k_tair": math.sqrt(50.0)}
    low, high, scale = result.ranges["k_w"]
    assert low == 1.0 and high == by_weight["k_w"].high
    assert "k_dsetpoint" not in result.ranges   # full-setpoint's own, not assessed here


def test_full_setpoint_raises_its_setpoint_weight_until_the_setpoints_reversals_stop_changing(tmp_path):
    """K_dsetpoint, assessed for full-setpoint alone, with the paper's three at eq. 37's centres;
    its high end meets the K_dpi_c-style criterion on the set-point's direction changes."""
    cfg = load_config(short_config(tmp_path))
    result = assess_ranges(cfg, ["full-setpoint"], workers=1)
    assert set(result.ranges) == {"k_dpic", "k_tair", "k_w", "k_dsetpoint"}
    s = next(s for s in result.sweeps if s.weight == "k_dsetpoint")
    assert s.held == {"k_dpic": math.sqrt(1000.0), "k_tair": math.sqrt(50.0), "k_w": math.sqrt(50.0)}
    series = [m["setpoint_reversals_per_min"] for m in s.metrics]
    at, tolerance = s.values.index(s.high), cfg.study.poi_tolerance_per_min
    assert all(abs(v - series[at]) <= tolerance for v in series[at:]), series
    assert at == 0 or any(abs(v - series[at - 1]) > tolerance for v in series[at:]), series
    assert series[0] > series[-1]   # a light move weight lets the set-point move back and forth
    assert "[sampling.k_dsetpoint]" in result.fragment()


def test_acstudy_ranges_writes_a_sampling_fragment_a_study_loads(tmp_path):
    cfg_dir = short_config(tmp_path / "cfg")
    fragment = tmp_path / "sampling.toml"
    result = runner.invoke(app, ["ranges", "--config", str(cfg_dir), "--workers", "1", "--output", str(fragment)])
    assert result.exit_code == 0, result.output
    assert "clutch-only: k_w swept" in result.stdout and "clutch-only: 1" in result.stderr
    (cfg_dir / "study.toml").write_text('scenarios = ["clutch-only"]\n\n[sampling]\n' + fragment.read_text())
    loaded = load_config(cfg_dir).study.sampling
    assert loaded.k_w.high > loaded.k_w.low == 1.0
    refused(["ranges", "--scenarios", "thermostat"], "--scenarios", "thermostat")


def test_the_papers_scenarios_share_a_range_and_full_setpoint_writes_its_own_edges(monkeypatch, tmp_path):
    """eq. 37 serves both of the paper's scenarios, so they share the union of their ranges;
    full-setpoint's differing edges are written as [sampling.full-setpoint.<weight>] and a study
    loads them, the paper's two keeping the shared ranges."""
    import study.analyses.ranges as ranges
    sweeps = [Sweep("clutch-only", "k_w", {}, high=56.0), Sweep("full", "k_w", {}, high=40.0),
              Sweep("full-setpoint", "k_w", {}, high=178.0)]
    result = RangeResult(sweeps, {"k_w": (1.0, 56.0, "log"), "k_dsetpoint": (1.0, 1e6, "log")}, [],
                         {"clutch-only": {"k_w": (1.0, 56.0, "log")}, "full": {"k_w": (1.0, 40.0, "log")},
                          "full-setpoint": {"k_w": (1.0, 178.0, "log"), "k_dsetpoint": (1.0, 1e6, "log")}},
                         ("clutch-only", "full"))
    assert result.own() == {"full-setpoint": {"k_w": (1.0, 178.0, "log")}}   # full's narrower edge is shared
    fragment = result.fragment()
    assert "[sampling.full-setpoint.k_w]\nlow = 1\nhigh = 178" in fragment
    assert "[sampling.full.k_w]" not in fragment and "[sampling.full-setpoint.k_dsetpoint]" not in fragment
    monkeypatch.setattr(ranges, "assess_ranges", lambda *args, **kwargs: result)
    written = tmp_path / "cfg" / "calibration" / "external.toml"
    written.parent.mkdir(parents=True)
    cli = runner.invoke(app, ["ranges", "--workers", "1", "--output", str(written)])
    assert cli.exit_code == 0, cli.output
    sampling = load_config(tmp_path / "cfg").study.sampling
    assert sampling.range_for("full-setpoint", "k_w").high == 178.0
    assert sampling.range_for("full", "k_w").high == sampling.k_w.high == 56.0


def test_the_assessment_shares_the_papers_scenarios_union_and_gives_full_setpoint_its_own(monkeypatch):
    """assess_ranges itself (its sweeps faked): the shared end of a weight is the larger of
    clutch-only's and full's, whatever full-setpoint's; full-setpoint's own differing ends are
    its scenario ranges; K_dsetpoint, which only full-setpoint studies, is shared as its own."""
    from study.analyses import ranges
    ends = {("clutch-only", "k_w"): 56.0, ("full", "k_w"): 40.0, ("full-setpoint", "k_w"): 178.0,
            ("clutch-only", "k_tair"): 7.5e3, ("full", "k_tair"): 1e5, ("full-setpoint", "k_tair"): 1e4,
            ("full-setpoint", "k_dsetpoint"): 1.8e6}

    def sweep(self, scenario, weight, held, low):
        return Sweep(scenario, weight, held, high=ends.get((scenario, weight), 1.0))

    monkeypatch.setattr(ranges.Assessment, "sweep", sweep)
    result = assess_ranges(load_config(None), ["clutch-only", "full", "full-setpoint"])
    assert result.shared_by == ("clutch-only", "full")
    assert result.ranges["k_w"][1] == 56.0 and result.ranges["k_tair"][1] == 1e5
    assert result.ranges["k_dsetpoint"][1] == 1.8e6
    assert result.own() == {"full-setpoint": {"k_w": (1.0, 178.0, "log"), "k_tair": (1.0, 1e4, "log")}}
    alone = assess_ranges(load_config(None), ["full-setpoint"])   # no paper scenario: its own are shared
    assert alone.ranges["k_w"][1] == 178.0 and alone.own() == {}


def test_each_scenario_samples_the_same_unit_draw_over_its_own_range(tmp_path):
    """A task's weight is its sample's unit-cube coordinate over its scenario's range: the same
    draw, so full-setpoint sample i sits where full sample i does, in its own range's scale."""
    from study.batch.run import plan_tasks
    from study.batch.sampling import draw_samples
    (tmp_path / "study.toml").write_text('scenarios = ["full", "full-setpoint"]\n\n[sampling]\nn_samples = 7\n\n'
                                         '[sampling.full-setpoint.k_w]\nlow = 2.0\nhigh = 200.0\nscale = "log"\n')
    cfg = load_config(tmp_path)
    samples = draw_samples(cfg.study.sampling, cfg.study.sampled_weights())
    tasks = {(t.scenario, t.sample_id): t.parameters for t in plan_tasks(cfg, samples)}
    shared = cfg.study.sampling.k_w
    for row in samples.itertuples():
        assert tasks["full", row.sample_id]["k_w"] == row.k_w
        assert tasks["full-setpoint", row.sample_id]["k_w"] == pytest.approx(2.0 * 100 ** row.unit_k_w, rel=1e-12)
        assert tasks["full-setpoint", row.sample_id]["k_tair"] == row.k_tair   # no own range: the shared one
    assert shared.high == pytest.approx(74.9894) and "full-setpoint k_w" in cfg.sampling_source


def test_study_toml_overrides_the_calibrations_scenario_ranges_weight_by_weight(tmp_path):
    """study.toml's [sampling.<weight>] replaces the calibration's ranges of that weight for every
    scenario (its scenario tables too); its [sampling.<scenario>.<weight>] replaces one."""
    from study.report.html import sampling_text
    shipped = load_config(None).study.sampling
    assert shipped.range_for("full-setpoint", "k_dpic").high == pytest.approx(421.697)
    assert "; full-setpoint samples its own K_Δπc 1–421.697 (log), from" in sampling_text(load_config(None))
    (tmp_path / "study.toml").write_text('[sampling.k_dpic]\nlow = 1.0\nhigh = 30.0\nscale = "log"\n')
    named = load_config(tmp_path).study.sampling
    assert named.range_for("full-setpoint", "k_dpic").high == named.range_for("full", "k_dpic").high == 30.0
    (tmp_path / "study.toml").write_text('[sampling.full-setpoint.k_tair]\nlow = 1.0\nhigh = 10.0\n')
    own = load_config(tmp_path).study.sampling
    assert own.range_for("full-setpoint", "k_tair") == own.range_for("full-setpoint", "k_tair").__class__(1.0, 10.0, "linear")
    assert own.range_for("full-setpoint", "k_dpic").high == pytest.approx(421.697)   # the calibration's still
    assert own.range_for("full", "k_tair") == shipped.k_tair
    # a scenario's range equal to the shared one is the shared one: not kept, not hashed
    (tmp_path / "study.toml").write_text('[sampling.full-setpoint.k_dpic]\nlow = 1.0\nhigh = 74989.4\nscale = "log"\n')
    same = load_config(tmp_path)
    assert same.study.sampling.scenario_ranges == ()
    (tmp_path / "study.toml").write_text('[sampling.k_dpic]\nlow = 1.0\nhigh = 74989.4\nscale = "log"\n')
    assert same.hash() == load_config(tmp_path).hash()
    # a study without full-setpoint neither samples nor hashes the calibration's table of it
    (tmp_path / "study.toml").write_text('scenarios = ["full"]\n')
    assert load_config(tmp_path).study.sampling.scenario_ranges == ()
    record = load_config(None)
    from study.config import ResolvedConfig
    assert ResolvedConfig.from_record(record.as_dict()).study == record.study   # the record's list form
    old = record.as_dict()   # a record from before scenarios had ranges of their own sampled none
    del old["study"]["sampling"]["scenario_ranges"]
    assert ResolvedConfig.from_record(old).study.sampling.scenario_ranges == ()


@pytest.mark.parametrize("text, fragments", [
    ('[sampling.full.k_dsetpoint]\nlow = 1.0\nhigh = 10.0\n', ("sampling.full.k_dsetpoint", "samples no k_dsetpoint")),
    ('[sampling.thermostat.k_w]\nlow = 1.0\nhigh = 10.0\n', ("sampling.thermostat.k_w", "not an SLMPC scenario")),
    ('[sampling.full-setpiont.k_w]\nlow = 1.0\nhigh = 10.0\n', ("sampling.full-setpiont.k_w", "did you mean 'full-setpoint'")),
    ('[sampling.full-setpoint.k_x]\nlow = 1.0\nhigh = 10.0\n', ("sampling.full-setpoint.k_x", "k_dpic")),
    ('[sampling.full-setpoint.k_w]\nlow = 10.0\nhigh = 1.0\n', ("sampling.full-setpoint.k_w", "high > low")),
    ('[sampling.full-setpoint.k_w]\nlow = 0.0\nhigh = 1.0\nscale = "log"\n', ("sampling.full-setpoint.k_w", "low > 0")),
    ('scenarios = ["full"]\n[sampling.full-setpoint.k_w]\nlow = 1.0\nhigh = 10.0\n',
     ("sampling.full-setpoint.k_w", "the study does not run 'full-setpoint'")),
    ('[sampling.full-setpoint.k_w]\nlow = 1.0\nhigh = 10.0\n[[sampling.scenario_ranges]]\nscenario = "full-setpoint"\n'
     'weight = "k_w"\nlow = 1.0\nhigh = 10.0\nscale = "log"\n', ("sampling.full-setpoint.k_w' is given twice",)),
    ('[sampling.full-setpoint.k_w]\nlow = 1.0\nhigh = 1e7\n', ("sampling.full-setpoint.k_w", "allowed")),
    ('[sampling.full-setpoint]\nk_w = 3\n', ("sampling.full-setpoint.k_w", "must be a table")),
    ('[sampling]\nfull-setpoint = 3\n', ("sampling.full-setpoint", "table of weight ranges")),
])
def test_a_bad_scenario_range_is_refused_naming_its_key(tmp_path, text, fragments):
    (tmp_path / "study.toml").write_text(text)
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path)
    assert "study.toml" in str(error.value), str(error.value)
    for fragment in fragments:
        assert fragment in str(error.value), str(error.value)


@pytest.mark.parametrize("text, fragments", [
    ('[sampling.full-setpoint.k_w]\nlow = 1.0\nhigh = 100.0\n', ("sampling.full-setpoint.k_w", "needs the shared [sampling.k_w]")),
    ('[sampling.k_dsetpoint]\nlow = 1.0\nhigh = 10.0\n[sampling.full.k_dsetpoint]\nlow = 1.0\nhigh = 10.0\n',
     ("sampling.full.k_dsetpoint", "samples no k_dsetpoint")),
])
def test_a_bad_calibration_file_is_refused_naming_that_file(tmp_path, text, fragments):
    (tmp_path / "study.toml").write_text("")
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "external.toml").write_text(text)
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path)
    assert str(error.value).startswith(str(tmp_path / "calibration" / "external.toml")), str(error.value)
    for fragment in fragments:
        assert fragment in str(error.value), str(error.value)


def test_a_shared_range_in_study_toml_says_whose_own_range_it_replaces(tmp_path):
    (tmp_path / "study.toml").write_text('[sampling.k_dpic]\nlow = 1.0\nhigh = 74989.4\nscale = "log"\n')
    cfg = load_config(tmp_path)
    assert cfg.study.sampling.range_for("full-setpoint", "k_dpic") == cfg.study.sampling.k_dpic
    assert "its [sampling.k_dpic] also replaces full-setpoint's own range of the calibration" in cfg.sampling_source


@pytest.mark.cycle
@pytest.mark.parametrize("preset", ["external", "mechanical", "paper-baseline"])
def test_each_presets_calibration_is_what_the_assessment_finds_on_it(preset):
    """study/calibration/<preset>.toml is the command's output on that preset (SC03, the study's
    three SLMPC scenarios), and a study of the preset samples it; external's is also the
    embedded [sampling] default."""
    from study.config import ResolvedConfig, load_config
    cfg = load_config(None, preset=preset)
    assert cfg.sampling_source.startswith(f"the calibration of preset {preset}")
    result = assess_ranges(cfg, workers=2)
    own = result.own()
    assert set(own) <= {"full-setpoint"}   # the paper's two share theirs
    for scenario in result.scenario_ranges:
        for weight in result.scenario_ranges[scenario]:
            low, high, scale = own.get(scenario, {}).get(weight, result.ranges[weight])
            calibrated = cfg.study.sampling.range_for(scenario, weight)
            assert (calibrated.low, calibrated.scale) == (low, scale), (scenario, weight)
            assert calibrated.high == pytest.approx(high, rel=1e-5), (scenario, weight)
    if preset == "external":
        assert ResolvedConfig().study.sampling == cfg.study.sampling


def test_a_study_samples_its_first_presets_calibration_unless_study_toml_names_a_range(tmp_path):
    from study.config import load_config
    mechanical = load_config(None, preset="mechanical").study.sampling
    assert mechanical.k_w.high == 100.0 and load_config(None).study.sampling.k_w.high == pytest.approx(74.9894)
    (tmp_path / "study.toml").write_text('presets = ["mechanical"]\n[sampling.k_w]\nlow = 2.0\nhigh = 20.0\n')
    named = load_config(tmp_path)
    assert (named.study.sampling.k_w.low, named.study.sampling.k_w.high) == (2.0, 20.0)
    assert named.study.sampling.k_tair == mechanical.k_tair
    assert "and " in named.sampling_source and "for k_w" in named.sampling_source
    own = tmp_path / "calibration"
    own.mkdir()
    (own / "mechanical.toml").write_text('[sampling.k_tair]\nlow = 1.0\nhigh = 10.0\nscale = "linear"\n')
    assert load_config(tmp_path).study.sampling.k_tair.high == 10.0   # the folder's own calibration
    (own / "mechanical.toml").write_text('[sampling.k_pe]\nlow = 1.0\nhigh = 10.0\n')
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path)
    assert "calibration/mechanical.toml" in str(error.value) and "'k_pe'" in str(error.value)


def test_a_study_without_full_setpoint_neither_draws_nor_hashes_its_weight(tmp_path):
    """configs/paper names the paper's three ranges and runs no full-setpoint: its ranges come
    from its study.toml alone, its samples have no k_dsetpoint column, and the range is not part
    of its identity (so its studies from before K_dsetpoint was sampled still match)."""
    from pathlib import Path
    from study.batch.sampling import draw_samples
    paper = load_config(Path(__file__).resolve().parents[1] / "configs" / "paper")
    assert paper.sampling_source.endswith("study.toml [sampling]")
    assert "k_dsetpoint" not in draw_samples(paper.study.sampling, paper.study.sampled_weights())
    plain, other = tmp_path / "plain", tmp_path / "other"
    for folder, extra in ((plain, ""), (other, '[sampling.k_dsetpoint]\nlow = 1.0\nhigh = 10.0\n')):
        folder.mkdir()
        (folder / "study.toml").write_text('scenarios = ["full"]\n' + extra)
    assert load_config(plain).hash() == load_config(other).hash()
    for folder in (plain, other):
        (folder / "study.toml").write_text((folder / "study.toml").read_text().replace('["full"]', '["full-setpoint"]'))
    assert load_config(plain).hash() != load_config(other).hash()


def test_a_calibration_without_the_setpoint_weight_takes_it_from_the_shipped_one_and_says_so(tmp_path):
    (tmp_path / "study.toml").write_text('presets = ["mechanical"]\n')
    (tmp_path / "calibration").mkdir()
    (tmp_path / "calibration" / "mechanical.toml").write_text(
        '[sampling.k_w]\nlow = 1.0\nhigh = 20.0\nscale = "log"\n')
    cfg = load_config(tmp_path)
    shipped = load_config(None, preset="mechanical").study.sampling
    assert cfg.study.sampling.k_w.high == 20.0 and cfg.study.sampling.k_dsetpoint == shipped.k_dsetpoint
    assert cfg.study.sampling.k_tair == shipped.k_tair
    assert "shipped" in cfg.sampling_source and "for k_dsetpoint" not in cfg.sampling_source.split("shipped")[0]


def test_a_sampled_range_the_controller_refuses_is_refused_when_the_configuration_loads(tmp_path):
    (tmp_path / "study.toml").write_text('[sampling.k_dsetpoint]\nlow = 2e6\nhigh = 5e8\nscale = "log"\n')
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path)
    assert "study.toml" in str(error.value) and "sampling.k_dsetpoint" in str(error.value) and "1e+08" in str(error.value)
