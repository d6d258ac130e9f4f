"""Held-out scoring: each controller family's equal-comfort winners, chosen on the study's own
cycle, run again on the other bundled cycles (``study.held_out_cycles``), with a baseline run on
each. A family whose saving holds only on the cycle it was chosen on shows it there.

The held-out runs are tasks of the study, in the same store, planned once every task of the
study's own cycle has a row (the winners are not known before). Their ids name the cycle and
the winner's task: ``<preset>.<cycle>.baseline`` and ``<preset>.<cycle>.<winner's id after the
preset>``, e.g. ``external.udds.full-relaxed-0123`` for ``external.full-relaxed-0123`` on UDDS.
Each row records the content hash of the cycle it ran on (``cycle_sha256``); a row whose cycle
has changed since is not trusted and runs again (:func:`stale_cycle_rows`).
"""

from __future__ import annotations

import dataclasses

import pandas as pd

from plant.drive_cycle import DriveCycleError, bundled_cycle
from study.batch.task import Task
from study.config import ResolvedConfig
from study.report.findings import chosen_task_ids, equal_comfort, family_runs

_CYCLES: dict[str, object] = {}


def held_out_config(config: ResolvedConfig, key: str) -> ResolvedConfig:
    """The study's configuration on the bundled cycle ``key`` (read once per process)."""
    if key not in _CYCLES:
        _CYCLES[key] = bundled_cycle(key)
    return dataclasses.replace(config, cycle=_CYCLES[key])


def held_out_cycles(config: ResolvedConfig, warn=None) -> list[str]:
    """The bundled cycles of ``study.held_out_cycles`` the study scores its winners on: not the
    study's own cycle (by content), and not one shorter than a configured run length (``warn``
    is told which and why)."""
    keys = []
    for key in config.study.held_out_cycles:
        other = held_out_config(config, key)
        if other.cycle.sha256 == config.cycle.sha256:
            continue
        try:
            for preset in config.plants:
                other.run_length_s(preset)
        except DriveCycleError as exc:
            if warn is not None:
                warn(f"held-out cycle {key!r} left out: {exc}")
            continue
        keys.append(key)
    return keys


def plan_held_out(config: ResolvedConfig, tasks: list[Task], rows: pd.DataFrame, warn=None) -> list[Task]:
    """The held-out tasks of a study whose own-cycle ``tasks`` have the result ``rows``: per
    preset and held-out cycle, the baseline and every family's equal-comfort winners
    (:func:`study.report.findings.chosen_task_ids`), with the winner's own parameters."""
    keys = held_out_cycles(config, warn)
    if not keys or rows.empty:
        return []
    by_id = {t.task_id: t for t in tasks}
    ok = rows[(rows.status == "ok") & rows.task_id.isin(by_id)]
    planned = []
    for preset in config.study.presets:
        runs, baseline = family_runs(ok, preset)
        if baseline is None:
            continue
        chosen = [by_id[t] for t in chosen_task_ids(equal_comfort(runs, baseline))]
        for key in keys:
            planned.append(Task(f"{preset}.baseline", preset, "baseline", "-", -1, {}).on_cycle(key))
            planned += [t.on_cycle(key) for t in chosen]
    return planned


def stale_cycle_rows(config: ResolvedConfig, tasks: list[Task], cycle_sha256: dict[str, str]) -> dict[str, str]:
    """Held-out task id -> why its stored row (whose cycle content hash is ``cycle_sha256[id]``)
    cannot be trusted: it ran on another version of its cycle than the bundled one now."""
    stale = {}
    for task in tasks:
        recorded = cycle_sha256.get(task.task_id)
        if task.cycle and recorded is not None:
            sha = held_out_config(config, task.cycle).cycle.sha256
            if recorded != sha:
                stale[task.task_id] = f"ran on cycle {task.cycle} with content {recorded}, not the bundled {sha}"
    return stale


def task_config(config: ResolvedConfig, task: Task) -> ResolvedConfig:
    """The configuration ``task`` runs with: the study's, on the task's own cycle if it has one."""
    return held_out_config(config, task.cycle) if task.cycle else config


def study_rows(config: ResolvedConfig, store, tasks: list[Task]) -> tuple[pd.DataFrame, list[Task]]:
    """The verified rows of the study's own ``tasks`` and of its held-out tasks (planned from
    them once all have a row), and the held-out tasks. Held-out rows of another cycle version
    are left out (the next 'acstudy run' runs them again)."""
    ids = [t.task_id for t in tasks]
    rows = store.verified_results(config.hash(), ids)
    own = rows[rows.task_id.isin(set(ids))]
    held = plan_held_out(config, tasks, own) if set(ids) <= set(own.task_id) else []
    held_ids, have = [t.task_id for t in held], set(rows.task_id)
    lacking = [t for t in held_ids if t not in have]
    if lacking:   # results.parquet rebuilt from the study's own tasks: read the held-out files too
        found = list(store.scan_tasks(config.hash(), lacking).rows.values())
        rows = pd.concat([rows, *found], ignore_index=True) if found else rows
    shas = dict(zip(rows.task_id, rows.cycle_sha256.astype(str))) if len(rows) else {}
    stale = stale_cycle_rows(config, held, shas)
    keep = (set(ids) | set(held_ids)) - set(stale)
    return rows[rows.task_id.isin(keep)].reset_index(drop=True), held
