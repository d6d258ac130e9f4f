"""The study's weight ranges: the ones study.toml names, the others from the calibration of the
study's first preset (``acstudy ranges``, the paper's 4.1 assessment), and each SLMPC scenario's
own where its edges differ from the union (``[sampling.<scenario>.<weight>]``).

Which range a scenario samples a weight over, first found first taken:

1. study.toml's ``[sampling.<scenario>.<weight>]``;
2. study.toml's ``[sampling.<weight>]`` (naming it replaces the calibration's ranges of that
   weight for every scenario, its scenario tables too);
3. the calibration's ``[sampling.<scenario>.<weight>]``, then its ``[sampling.<weight>]``: the
   configuration directory's ``calibration/<preset>.toml`` if it has the weight, else the shipped
   ``study/calibration/<preset>.toml``, else the embedded defaults (external's). A weight's
   shared and scenario ranges come from one file together.

A scenario table must name a scenario the study runs (study.toml) or come with its weight's
shared table (a calibration file); one equal to the shared range is dropped, so it changes
neither the report nor the study's identity.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from plant.configuration import ConfigError, did_you_mean, from_mapping, load_toml
from study.settings import SAMPLED_WEIGHTS, Sampling, ScenarioRange, StudyConfig, WeightRange
from study import families

#: The weight ranges ``acstudy ranges`` found for each shipped preset (``calibration/<preset>.toml``).
SHIPPED_CALIBRATION = Path(__file__).resolve().parent / "calibration"


def is_scenario_key(key: str, value) -> bool:
    """A key of ``[sampling]`` that names a scenario's own table: a family, package.module:Class,
    or any other table that is not one of :class:`Sampling`'s keys nor close to a weight's name
    (a misspelt scenario is then refused with the family names, a misspelt weight with the keys)."""
    if key in families.FAMILIES or ":" in key:
        return True
    return (isinstance(value, dict) and key not in {f.name for f in dataclasses.fields(Sampling)}
            and not did_you_mean(key, SAMPLED_WEIGHTS))


def split_sampling(table, file: str) -> tuple[dict, tuple[ScenarioRange, ...]]:
    """``[sampling]`` without its scenario tables, and those tables as :class:`ScenarioRange` s
    (checked here, so a message names ``sampling.<scenario>.<weight>``)."""
    if not isinstance(table, dict):
        return table, ()
    shared, own = {}, []
    for key, value in table.items():
        if not is_scenario_key(key, value):
            shared[key] = value
            continue
        if not isinstance(value, dict):
            raise ConfigError(f"{file}: key 'sampling.{key}' must be a table of weight ranges, "
                              f"[sampling.{key}.<weight>] with low, high and scale")
        for weight, limits in value.items():
            where = f"sampling.{key}.{weight}"
            if weight not in SAMPLED_WEIGHTS:
                raise ConfigError(f"{file}: unknown key '{where}'; allowed weights here: {', '.join(SAMPLED_WEIGHTS)}")
            if not isinstance(limits, dict):
                raise ConfigError(f"{file}: key '{where}' must be a table (low, high, scale)")
            unknown = sorted(set(limits) - {f.name for f in dataclasses.fields(WeightRange)})
            if unknown:
                raise ConfigError(f"{file}: unknown key '{where}.{unknown[0]}'; allowed keys here: high, low, scale")
            own.append(from_mapping(ScenarioRange, {"scenario": key, "weight": weight, **limits}, file=file,
                                    prefix=f"{where}."))
    return shared, tuple(own)


def calibration_file(path: Path) -> tuple[dict, tuple[ScenarioRange, ...]]:
    """A calibration file's shared ranges (``[sampling.<weight>]`` tables, as parsed) and its
    scenarios' own, checked: nothing else, and no scenario range without its weight's shared one."""
    table = load_toml(path)
    ranges, own = split_sampling(table.get("sampling"), str(path))
    unknown = sorted(set(table) - {"sampling"}) or sorted(set(ranges or {}) - set(SAMPLED_WEIGHTS))
    if unknown or not isinstance(ranges, dict):
        raise ConfigError(f"{path}: expected only " + ", ".join(f"[sampling.{w}]" for w in SAMPLED_WEIGHTS)
                          + " and [sampling.<scenario>.<weight>] tables, as 'acstudy ranges --output' writes"
                          + (f"; found {unknown[0]!r}" if unknown else ""))
    for r in own:
        if r.weight not in ranges:
            raise ConfigError(f"{path}: key 'sampling.{r.scenario}.{r.weight}': a scenario's own range needs the "
                              f"shared [sampling.{r.weight}] in the same file (what the other scenarios sample), "
                              "as 'acstudy ranges --output' writes")
    return ranges, own


def calibrated(study: StudyConfig, shared_table, own: tuple[ScenarioRange, ...], directory: Path | None,
               study_file: str) -> tuple[StudyConfig, str]:
    """The study with its weight ranges (module docstring), from study.toml's ``[sampling]``
    table without its scenario tables (``shared_table``) and those tables (``own``,
    :func:`split_sampling`). Returns the study and where its ranges come from, in words."""
    sampled = study.sampled_weights()
    named = set(shared_table or {}) & set(SAMPLED_WEIGHTS)
    pairs = {(r.scenario, r.weight) for r in own}
    for r in own:
        if r.scenario not in study.scenarios:
            raise ConfigError(f"{study_file}: key 'sampling.{r.scenario}.{r.weight}': the study does not run "
                              f"{r.scenario!r} (scenarios = {list(study.scenarios)}); add it there or remove the table")
    preset = study.presets[0]
    shipped = SHIPPED_CALIBRATION / f"{preset}.toml"
    folder = Path(directory) / "calibration" / f"{preset}.toml" if directory is not None else None
    available = [p for p in (folder, shipped) if p is not None and p.is_file()]
    parsed = {path: calibration_file(path) for path in available}   # each read and checked once
    files = available if not set(sampled) <= named else []
    sampling, taken_from = study.sampling, {}
    scenario_ranges = {w: [r for r in Sampling().scenario_ranges if r.weight == w] for w in sampled if w not in named}
    for path in files:
        ranges, file_own = parsed[path]
        taken = {w: ranges[w] for w in sampled if w in ranges and w not in named and w not in taken_from}
        if taken:
            sampling = from_mapping(Sampling, taken, file=str(path), prefix="sampling.", base=sampling)
            taken_from.update({w: path for w in taken})
            scenario_ranges.update({w: [r for r in file_own if r.weight == w] for w in taken})
    calibration = [r for rs in scenario_ranges.values() for r in rs
                   if (r.scenario, r.weight) not in pairs and r.scenario in study.scenarios]
    # study.toml's [sampling.<weight>] serves every scenario: say whose own range it replaces
    replaced = sorted({(r.scenario, r.weight) for r in Sampling().scenario_ranges + tuple(
        r for _, scenario_own in parsed.values() for r in scenario_own)
        if r.weight in named and r.weight in sampled and r.scenario in study.scenarios and (r.scenario, r.weight) not in pairs})
    order = {s: i for i, s in enumerate(study.scenarios)}
    chosen = sorted(own + tuple(calibration), key=lambda r: (order.get(r.scenario, len(order)), SAMPLED_WEIGHTS.index(r.weight)))
    # a scenario's range equal to the shared one samples the same weights: neither kept nor hashed
    chosen = [r for r in chosen if r.weight not in sampled or r.weight_range() != getattr(sampling, r.weight)]
    try:
        sampling = dataclasses.replace(sampling, scenario_ranges=tuple(chosen))
    except ConfigError as exc:
        raise ConfigError(f"{study_file}: {exc}") from None
    study = dataclasses.replace(study, sampling=sampling)
    files_of = {w: str(taken_from.get(w, study_file)) for w in sampled}
    check_weight_bounds(sampling, sampled, files_of,
                        {(r.scenario, r.weight): str(study_file if (r.scenario, r.weight) in pairs else taken_from.get(r.weight, study_file))
                         for r in chosen})
    note = "".join(f" (its [sampling.{w}] also replaces {scenario}'s own range of the calibration)"
                   for scenario, w in replaced)
    if set(sampled) <= named:
        return study, f"{study_file} [sampling]{note}"
    if not taken_from and not available:
        return study, f"the embedded defaults (no calibration of preset {preset!r}: acstudy ranges makes one)"
    parts = [f"the calibration of preset {preset} ({path.name}{', shipped' if path == shipped and folder in files else ''}, "
             f"acstudy ranges)" + ("" if len(set(taken_from.values())) == 1 else
                                    f" for {', '.join(w for w in sampled if taken_from.get(w) == path)}")
             for path in dict.fromkeys(taken_from.values())]
    source = " and ".join(parts) or "the embedded defaults"
    if named or pairs:
        source += f", and {study_file} for {', '.join(sorted(named & set(sampled)) + sorted(f'{s} {w}' for s, w in pairs))}"
    return study, source + note


def check_weight_bounds(sampling: Sampling, weights, files: dict[str, str],
                        scenario_files: dict[tuple[str, str], str] | None = None) -> None:
    """Refuse a sampled range the controller would refuse: every task of it would fail."""
    from mpc.parameters import Weights
    bounds = {f.name: (f.metadata["lo"], f.metadata["hi"]) for f in dataclasses.fields(Weights)}
    checked = [(f"sampling.{w}", getattr(sampling, w), bounds[w], files[w]) for w in weights]
    checked += [(f"sampling.{r.scenario}.{r.weight}", r.weight_range(), bounds[r.weight],
                 (scenario_files or {}).get((r.scenario, r.weight), files.get(r.weight, "study.toml")))
                for r in sampling.scenario_ranges]
    for key, r, (lo, hi), file in checked:
        if r.low < lo or r.high > hi:
            raise ConfigError(f"{file}: key '{key}': the range {r.low:g}-{r.high:g} leaves the "
                              f"controller's allowed {lo:g}-{hi:g} for {key.rsplit('.', 1)[1]} (mpc.toml "
                              "[weights]); every sample beyond it would fail")
