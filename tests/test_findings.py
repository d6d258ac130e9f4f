"""The report's findings: equal-comfort budgets, winners, fronts per family (synthetic rows)."""

import math

import moocore
import numpy as np
import pandas as pd
import pytest

from study.report.findings import baseline_comfort, equal_comfort, mark_fronts, non_dominated, winners, PresetFindings
from study.report.sentences import summary_sentences
from pareto_oracle import hypervolume_3d, non_dominated as oracle_front


def rows():
    def r(task, scenario, rmse, energy, freq, settled=None, clutch="-"):
        return {"task_id": task, "scenario": scenario, "clutch": clutch, "family": scenario,
                "rmse_c": rmse, "rmse_settled_c": rmse - 3.0 if settled is None else settled,
                "energy_total_kj": energy, "clutch_changes_per_min": freq}
    return pd.DataFrame([
        r("b", "baseline", 4.40, 1350.0, 0.0),
        r("t1", "thermostat", 4.45, 1300.0, 10.0),
        r("t2", "thermostat", 4.80, 1250.0, 8.0),
        r("s1", "setpoint", 4.60, 1260.0, 0.0),
        r("m1", "clutch-only", 4.42, 1290.0, 3.0, clutch="relaxed"),
        r("m2", "clutch-only", 5.30, 1100.0, 20.0, clutch="relaxed"),
        r("f1", "full", 4.39, 1400.0, 0.0, clutch="relaxed"),
    ])


def test_equal_comfort_picks_the_lowest_energy_inside_each_budget():
    frame = rows()
    table = equal_comfort(frame, frame.iloc[0])
    whole = table[table.rmse == "whole"].set_index(["budget_k", "family"])
    assert whole.loc[(0.0, "full"), "energy_total_kj"] == 1400.0        # only f1 is within 4.40
    assert math.isnan(whole.loc[(0.0, "thermostat"), "energy_total_kj"])
    assert whole.loc[(0.1, "clutch-only"), "task_id"] == "m1"           # m2 is outside 4.50
    assert whole.loc[(0.25, "setpoint"), "energy_total_kj"] == 1260.0
    assert whole.loc[(1.0, "clutch-only"), "task_id"] == "m2"
    assert whole.loc[(0.5, "thermostat"), "saving_pct"] == pytest.approx(100 * (1 - 1250 / 1350))
    win = {b: (f, g) for b, f, _e, g in winners(table, "whole")}
    assert win[0.1][0] == "clutch-only" and win[0.5][0] == "thermostat"
    assert win[0.1][1] == pytest.approx(100 * (1 - 1300 / 1350) - 100 * (1 - 1290 / 1350))


def test_summary_names_the_winner_of_every_budget():
    frame = mark_fronts(rows())
    found = PresetFindings("external", frame.iloc[0], frame, pd.DataFrame(), equal_comfort(frame, frame.iloc[0]),
                           pd.DataFrame(), pd.DataFrame())
    text = " ".join(summary_sentences(found, "SC03"))
    assert "+0.5 K thermostat (-7.4 %, 8.0/min)" in text and "+0.1 K clutch-only (-4.4 %, 3.0/min)" in text
    assert "+1 K clutch-only (-18.5 %, 20.0/min)" in text
    # at the baseline's comfort (both RMSEs <= 4.40 / 1.40) only f1 keeps it, and uses more energy
    assert "no family saves energy: the closest, full, uses 3.7 % more at 0.0 clutch changes a minute" in text
    assert "at 2 of 5 whole-cycle and" in text   # clutch-only wins +0.1 and +1 K, the peers the rest


def test_summary_holds_the_slmpc_that_saves_most_to_the_best_peers_clutch_rate():
    """Where the SLMPC that saves most at the baseline's comfort cycles the clutch more often than
    the best peer there, the findings also name the best SLMPC within the peer's clutch rate."""
    extra = pd.DataFrame([
        {**rows().iloc[1].to_dict(), "task_id": "t3", "rmse_c": 4.39, "rmse_settled_c": 1.30, "energy_total_kj": 1320.0,
         "clutch_changes_per_min": 10.0},
        {**rows().iloc[4].to_dict(), "task_id": "m3", "rmse_c": 4.38, "rmse_settled_c": 1.30, "energy_total_kj": 1280.0,
         "clutch_changes_per_min": 30.0},
        {**rows().iloc[4].to_dict(), "task_id": "m4", "rmse_c": 4.39, "rmse_settled_c": 1.30, "energy_total_kj": 1330.0,
         "clutch_changes_per_min": 5.0}])
    frame = mark_fronts(pd.concat([rows(), extra], ignore_index=True))
    found = PresetFindings("external", frame.iloc[0], frame, pd.DataFrame(), equal_comfort(frame, frame.iloc[0]),
                           pd.DataFrame(), pd.DataFrame())
    text = " ".join(summary_sentences(found, "SC03"))
    assert "clutch-only saves 5.2 % at 30.0 clutch changes a minute (1280.0 kJ, m3)" in text
    assert ("Within the thermostat's 10.0 clutch changes a minute, the best SLMPC at that comfort is "
            "clutch-only, which saves 1.5 % at 5.0 clutch changes a minute (m4); the paper's full uses 3.7 % "
            "more at 0.0 clutch changes a minute.") in text
    at = baseline_comfort(frame, frame.iloc[0], max_clutch_per_min=10.0)
    assert set(at.task_id) == {"t3", "m4", "f1"}


def test_the_clutch_rate_frontier_holds_each_family_to_each_rate_at_the_baseline_comfort():
    """clutch_rate_frontier: per cap (then any rate) each family's lowest W_T at the baseline's
    comfort among runs changing the clutch at most that often; the page marks each cap's best."""
    from study.report.findings import clutch_rate_frontier
    from study.report.tables import rate_frontier_view
    frame = pd.concat([rows(), pd.DataFrame([
        {**rows().iloc[4].to_dict(), "task_id": "m3", "rmse_c": 4.38, "rmse_settled_c": 1.30, "energy_total_kj": 1280.0,
         "clutch_changes_per_min": 30.0},
        {**rows().iloc[4].to_dict(), "task_id": "m4", "rmse_c": 4.39, "rmse_settled_c": 1.30, "energy_total_kj": 1330.0,
         "clutch_changes_per_min": 5.0},
        {**rows().iloc[1].to_dict(), "task_id": "t3", "rmse_c": 4.39, "rmse_settled_c": 1.30, "energy_total_kj": 1320.0,
         "clutch_changes_per_min": 10.0}])], ignore_index=True)
    table = clutch_rate_frontier(frame, frame.iloc[0], (0.0, 5.0, 10.0))
    pick = {(r.max_clutch_per_min, r.family): r.task_id for r in table.itertuples()}
    assert pick == {(0.0, "full"): "f1", (5.0, "clutch-only"): "m4", (5.0, "full"): "f1",
                    (10.0, "clutch-only"): "m4", (10.0, "thermostat"): "t3", (10.0, "full"): "f1",
                    (math.inf, "clutch-only"): "m3", (math.inf, "thermostat"): "t3", (math.inf, "full"): "f1"}
    found = PresetFindings("external", frame.iloc[0], frame, pd.DataFrame(), pd.DataFrame(), pd.DataFrame(),
                           pd.DataFrame(), rate_frontier=table)
    view = rate_frontier_view(found)
    assert view["headings"] == ["controller family", "≤ 0 /min", "≤ 5 /min", "≤ 10 /min", "any rate"]
    cells = {row[0][1]: row[1:] for row in view["rows"]}
    assert cells["thermostat"][0] == ("none", "none") and cells["thermostat"][2][0] == "win"   # 2.2 % beats 1.5 %
    assert cells["clutch-only"][3][0] == "win" and cells["full"][0][0] == "win"


def test_baseline_comfort_needs_both_rmses():
    frame = rows()
    frame.loc[frame.task_id == "m1", "rmse_c"] = 4.40     # whole-cycle at the baseline's ...
    frame.loc[frame.task_id == "m1", "rmse_settled_c"] = 1.41   # ... settled 0.01 K worse
    at = baseline_comfort(frame, frame.iloc[0])
    assert list(at.family) == ["full"] and at.saving_pct.iloc[0] == pytest.approx(100 * (1 - 1400 / 1350))
    frame.loc[frame.task_id == "m1", "rmse_settled_c"] = 1.40
    at = baseline_comfort(frame, frame.iloc[0])
    assert list(at.family) == ["clutch-only", "full"] and at.task_id.iloc[0] == "m1"


def test_fronts_are_marked_jointly_and_per_family():
    extra = rows().iloc[[1]].assign(task_id="x", rmse_c=4.9, rmse_settled_c=1.9, energy_total_kj=1320.0,
                                     clutch_changes_per_min=12.0)   # dominated by t2 on all three
    frame = mark_fronts(pd.concat([rows(), extra], ignore_index=True))
    joint = dict(zip(frame.task_id, frame.pareto_joint_whole))
    own = dict(zip(frame.task_id, frame.pareto_family_whole))
    assert joint["m2"] and joint["f1"] and joint["b"] and not joint["x"]
    assert own["t1"] and own["t2"] and not own["x"]
    assert not joint["t1"] and own["t1"]   # m1 beats t1 on every metric, t1 leads its own family


@pytest.mark.parametrize("seed", range(20))
def test_moocore_front_and_hypervolume_equal_the_exact_oracle(seed):
    """findings uses moocore; tests/pareto_oracle.py's plain computation is the oracle. Integer grids give
    ties in one objective and duplicate points; duplicates of a front point all stay on it."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 80))
    cloud = rng.integers(0, 6, (n, 3)).astype(float) if seed % 2 else rng.uniform(0, 1, (n, 3))
    cloud = np.vstack([cloud, cloud[rng.integers(0, n, max(1, n // 4))]])  # duplicates
    assert (non_dominated(cloud) == oracle_front(cloud)).all()
    for ref in ([6.0, 6.0, 6.0], [3.0, 4.0, 2.5], list(np.quantile(cloud, 0.7, axis=0))):
        assert moocore.hypervolume(cloud, ref=ref) == pytest.approx(hypervolume_3d(cloud, ref), rel=1e-12, abs=1e-12)


def test_duplicate_points_on_the_front_all_count():
    pts = np.array([[1, 2, 3], [1, 2, 3], [2, 2, 3], [0, 5, 5], [0, 5, 5]], dtype=float)
    assert list(non_dominated(pts)) == [True, True, False, True, True]


def test_figure4_marks_the_baseline_with_a_solid_3d_symbol_and_titles_the_settled_views():
    from study.report.figures import figure4
    frame = mark_fronts(rows())
    found = PresetFindings("external", frame.iloc[0], frame, pd.DataFrame(), equal_comfort(frame, frame.iloc[0]),
                           pd.DataFrame(), pd.DataFrame())
    whole, settled = figure4(found, "whole"), figure4(found, "settled")
    [marker] = [t.marker for t in whole[0][1].data if t.name == "baseline"]
    assert marker.symbol == "diamond"   # a 3-D 'x' renders as an empty box
    titles = [fig.layout.title.text for _, fig in whole + settled]
    assert len(set(titles)) == 8 and all("settled" in t for t in titles[4:])


def test_the_spread_counts_samples_on_the_baseline_cycling_and_past_the_edge():
    from study.report.findings import sample_spread
    frame = rows().assign(clutch_changes=lambda f: (f.clutch_changes_per_min * 9.93).round())
    extra = frame.iloc[[4]].assign(task_id="m3", energy_total_kj=1350.05, clutch_changes=0,
                                   clutch_changes_per_min=0.0, rmse_c=4.40)      # the baseline again
    edge = frame.iloc[[4]].assign(task_id="m4", energy_total_kj=200.0, rmse_c=25.0)   # cooling off
    frame = pd.concat([frame, extra, edge], ignore_index=True)
    spread = sample_spread(frame, frame.iloc[0], 10.0).set_index("family")
    assert list(spread.index) == ["clutch-only", "full"]    # SLMPC families only
    clutch = spread.loc["clutch-only"]                       # m1 1290, m2 1100, m3 1350.05, m4 200
    assert clutch.runs == 4 and clutch.same_as_baseline_pct == 25.0 and clutch.off_edge_pct == 25.0
    assert clutch.clutch_cycling_pct == 75.0 and clutch.clutch_changes_per_min == 20.0
    q1, q3 = np.quantile([1290.0, 1100.0, 1350.05, 200.0], [0.25, 0.75])
    assert clutch.energy_iqr_pct == pytest.approx(100 * (q3 - q1) / 1350.0)
