"""What a study found, in words (no HTML): the sentences the report and the terminal print,
computed from the tables of :mod:`study.report.findings`. A mechanism is stated only where a
table measures it; the paper's numbers are quoted as its."""

from __future__ import annotations

import math

from study import families
from study.paper import BASELINE, POINTS_OF_INTEREST
from study.report.findings import PresetFindings, baseline_comfort, held_out_winners, winners


#: The smallest saving [% of the baseline's energy] the findings call a saving: the one decimal
#: they print (a run that equals the baseline "saves 0.0 %").
SAVING_SHOWN_PCT = 0.05


def _saving(saving_pct: float, per_min: float) -> str:
    """'saves 3.9 % at 0.0 clutch changes a minute' (or 'uses 1.2 % more', 'ties the baseline's energy')."""
    amount = ("ties the baseline's energy" if abs(saving_pct) < SAVING_SHOWN_PCT else
              f"saves {saving_pct:.1f} %" if saving_pct > 0 else f"uses {-saving_pct:.1f} % more")
    return f"{amount} at {per_min:.1f} clutch changes a minute"


def summary_sentences(found: PresetFindings, cycle_name: str) -> list[str]:
    """The findings in words, computed from the tables: the baseline; who saves most at its
    comfort, by how much and at what clutch rate, beside the best peer and the paper's two
    scenarios; who wins each comfort budget, and how many of them an SLMPC wins."""
    b = found.baseline
    if b is None:
        return [f"Preset {found.preset}: the baseline has not finished, so nothing can be compared yet."]
    settled = "no" if math.isnan(b.rmse_settled_c) else f"{b.rmse_settled_c:.2f} °C"
    text = [f"Preset {found.preset} on {cycle_name}: the baseline uses {b.energy_total_kj:.1f} kJ at "
            f"{b.rmse_c:.2f} °C whole-cycle and {settled} settled RMSE."]
    at = baseline_comfort(found.runs, b)
    if len(at):
        top = at.iloc[0]
        peers = at[at.family.map(families.is_peer).astype(bool)]
        others = []
        if len(peers) and peers.iloc[0].family != top.family:
            p = peers.iloc[0]
            others.append(f"the best rule-based peer, {p.family}, {_saving(p.saving_pct, p.clutch_changes_per_min)}")
        for name in ("full", "clutch-only"):
            row = at[at.family == name]
            if len(row) and name != top.family:
                others.append(f"the paper's {name} SLMPC {_saving(row.iloc[0].saving_pct, row.iloc[0].clutch_changes_per_min)}")
        missing = [n for n in ("full", "clutch-only") if n in set(found.runs.family) and n not in set(at.family)]
        others += [f"no {n} sample keeps that comfort" for n in missing]
        lead = (f"{top.family} {_saving(top.saving_pct, top.clutch_changes_per_min)}"
                if top.saving_pct >= SAVING_SHOWN_PCT else
                f"no family saves energy: the closest, {top.family}, {_saving(top.saving_pct, top.clutch_changes_per_min)}")
        text.append(f"At the baseline's comfort (both RMSEs at most the baseline's), {lead} ({top.energy_total_kj:.1f} kJ, "
                    f"{top.task_id})" + ("; " + "; ".join(others) if others else "") + ".")
        if len(peers) and not families.is_peer(top.family) and top.clutch_changes_per_min > peers.iloc[0].clutch_changes_per_min:
            text[-1] += " " + _within_peer_rate(found, b, peers.iloc[0])   # one paragraph: the report shows two
    else:
        text.append("No run of any family keeps the baseline's comfort (both RMSEs at most the baseline's).")
    for kind, label in (("whole", "whole-cycle"), ("settled", "settled")):
        results = winners(found.equal_comfort, kind)
        if not results:
            continue
        table = found.equal_comfort[found.equal_comfort.rmse == kind].set_index(["budget_k", "family"])
        parts = []
        for budget, family, _energy, _gap in results:
            r = table.loc[(budget, family)]
            parts.append(f"+{budget:g} K {family} ({-r.saving_pct + 0.0:+.1f} %, {r.clutch_changes_per_min:.1f}/min)")
        text.append(f"Lowest energy within the {label} RMSE budgets: {'; '.join(parts)}.")
    tally = slmpc_tally(found)
    return text + ([tally] if tally else [])


def _within_peer_rate(found: PresetFindings, b, peer) -> str:
    """The SLMPCs at the baseline's comfort held to the best peer's clutch rate: the clutch wear
    the peer's saving costs (the SLMPC that saves most cycles more often)."""
    rate = peer.clutch_changes_per_min
    held = baseline_comfort(found.runs, b, max_clutch_per_min=rate)
    slmpc = held[~held.family.map(families.is_peer).astype(bool)]
    head = f"Within the {peer.family}'s {rate:.1f} clutch changes a minute, "
    if slmpc.empty:
        return head + "no SLMPC sample keeps the baseline's comfort."
    s = slmpc.iloc[0]
    paper = [f"the paper's {r.family} {_saving(r.saving_pct, r.clutch_changes_per_min)}"
             for r in slmpc.itertuples() if r.family in ("full", "clutch-only") and r.family != s.family]
    return (head + f"the best SLMPC at that comfort is {s.family}, which {_saving(s.saving_pct, s.clutch_changes_per_min)} "
            f"({s.task_id})" + "".join(f"; {p}" for p in paper) + ".")


def slmpc_tally(found: PresetFindings) -> str:
    """'An SLMPC is at least as good as the best rule-based peer at n of N whole-cycle and m of M
    settled budgets.' ('' before there is an equal-comfort table)."""
    counts = []
    for kind, label in (("whole", "whole-cycle"), ("settled", "settled")):
        results = winners(found.equal_comfort, kind) if not found.equal_comfort.empty else []
        if results:
            won = sum(1 for _b, family, _e, gap in results
                      if not families.is_peer(family) or (not math.isnan(gap) and gap <= 0))
            counts.append(f"{won} of {len(results)} {label}")
    return f"An SLMPC is at least as good as the best rule-based peer at {' and '.join(counts)} budgets." if counts else ""


def held_out_sentences(found: PresetFindings) -> list[str]:
    """The held-out scoring in words: per held-out cycle, how many budgets each family wins among
    the winners chosen on the study's cycle that keep the budget there."""
    if found.held_out.empty:
        return []
    table = held_out_winners(found.held_out)
    held = table[table.scored_on == "held out"]
    if held.empty:
        return []
    chosen = table[table.scored_on == "chosen"].cycle.iloc[0]
    parts = []
    for cycle, group in held.groupby("cycle", sort=False):
        tally = group.family.value_counts()
        parts.append(f"{cycle}: " + ", ".join(f"{family} {count}" for family, count in tally.items()))
    own = table[table.scored_on == "chosen"].family.value_counts()
    scored = found.held_out[found.held_out.scored_on == "held out"]
    keeps = scored.groupby("family", sort=False).within_budget.mean().sort_values(ascending=False, kind="stable")
    return [f"Chosen on {chosen} and scored on {', '.join(dict.fromkeys(held.cycle))} (not chosen there), the "
            f"{len(own) and int(own.sum())} budgets (whole-cycle and settled, +0 … +1 K) are won by "
            + "; ".join(parts) + f" (on {chosen}: " + ", ".join(f"{f} {c}" for f, c in own.items())
            + "). 'none': no family's winner keeps that budget on that cycle. Each family's winners keep "
            "their budget on the held-out cycles in " + ", ".join(f"{100 * v:.0f} % ({f})" for f, v in keeps.items())
            + " of the cases."]


def paper_sentences(found: PresetFindings) -> list[str]:
    """What the paper reports beside ours: its SLMPC's POI savings against its baseline, and
    both baselines' comfort (quoted and computed; no mechanism claimed)."""
    b = found.baseline
    if b is None:
        return []
    full = [v for entry in POINTS_OF_INTEREST.values() if (v := entry.get("full"))]
    savings = [100 * (1 - v["energy_total_kj"] / BASELINE["energy_total_kj"]) for v in full]
    rmses = [v["rmse_c"] for v in full]
    return [f"The paper (GT-Suite, SC03) reports its full SLMPC at POIs 1–{len(full)} saving "
            f"{min(savings):.0f}–{max(savings):.0f} % against its baseline's {BASELINE['energy_total_kj']:.1f} kJ, "
            f"at whole-cycle RMSEs of {min(rmses):.2f}–{max(rmses):.2f} °C, all below its baseline's "
            f"{BASELINE['rmse_c']:.2f} °C: its savings come with better comfort than its baseline's. "
            f"Our baseline on {found.preset} reaches {b.rmse_c:.2f} °C whole-cycle, "
            f"{'within' if min(rmses) <= b.rmse_c <= max(rmses) else 'below' if b.rmse_c < min(rmses) else 'above'} "
            f"that range and {abs(BASELINE['rmse_c'] - b.rmse_c):.2f} K "
            f"{'below' if b.rmse_c < BASELINE['rmse_c'] else 'above'} the paper's baseline"
            + (", so the comfort the paper's SLMPC gained over its baseline is not there to gain here"
               if b.rmse_c <= max(rmses) else "")
            + ". The paper's plant and baseline logic are not available to measure further why the savings differ."]
