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


def test_the_command_says_how_much_of_k_ws_union_range_lies_past_a_scenarios_edge(monkeypatch):
    """One [sampling] serves every scenario: where one scenario's K_W edge is below the written
    end, the share of the range (in its scale) past that edge is printed; none where they agree."""
    import study.analyses.ranges as ranges
    sweeps = [Sweep("clutch-only", "k_w", {}, high=100.0), Sweep("full", "k_w", {}, high=75.0),
              Sweep("full", "k_tair", {}, high=10.0)]
    union = RangeResult(sweeps, {"k_w": (1.0, 100.0, "log"), "k_tair": (1.0, 1e5, "log")}, [])
    [(scenario, own, share)] = union.past_edge()
    assert (scenario, own) == ("full", 75.0) and share == pytest.approx(math.log(100 / 75) / math.log(100))
    linear = RangeResult(sweeps[:2], {"k_w": (1.0, 100.0, "linear")}, [])
    assert linear.past_edge()[0][2] == pytest.approx(25 / 99)
    assert RangeResult(sweeps[:1], {"k_w": (1.0, 100.0, "log")}, []).past_edge() == []
    monkeypatch.setattr(ranges, "assess_ranges", lambda *args, **kwargs: union)
    result = runner.invoke(app, ["ranges", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert ("note: k_w's range ends at 100, the union over the scenarios; full stops air-conditioning "
            "past 75 at the held weights, so 6 % of the range (log) lies past its edge") in result.stdout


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
    for weight, (low, high, scale) in result.ranges.items():
        calibrated = getattr(cfg.study.sampling, weight)
        assert (calibrated.low, calibrated.scale) == (low, scale), weight
        assert calibrated.high == pytest.approx(high, rel=1e-5), weight
        if preset == "external":
            assert getattr(ResolvedConfig().study.sampling, weight) == calibrated, weight


def test_a_study_samples_its_first_presets_calibration_unless_study_toml_names_a_range(tmp_path):
    from study.config import load_config
    mechanical = load_config(None, preset="mechanical").study.sampling
    assert mechanical.k_w.high == 100.0 and load_config(None).study.sampling.k_w.high == pytest.approx(56.2341)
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
    (tmp_path / "study.toml").write_text('[sampling.k_dsetpoint]\nlow = 2e6\nhigh = 5e6\nscale = "log"\n')
    with pytest.raises(ConfigError) as error:
        load_config(tmp_path)
    assert "study.toml" in str(error.value) and "sampling.k_dsetpoint" in str(error.value) and "1e+06" in str(error.value)
