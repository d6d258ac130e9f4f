"""One closed-loop task of a study: what a worker runs and the row it writes."""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Task:
    task_id: str
    preset: str            # plant preset (plant/presets/)
    scenario: str          # baseline, thermostat, setpoint, clutch-only, full
    clutch: str            # the SLMPC's treatment, mpc.parameters.CLUTCH_TREATMENTS ("-" otherwise)
    sample_id: int         # LHS sample or peer grid point; -1 for the baseline
    parameters: dict       # the family's parameters (weights, bands, set-point offset)
    module: str = ""       # imported by a worker to register the family (study.families.Family.module)
    #: a bundled cycle the task runs on instead of the study's (held-out scoring,
    #: :mod:`study.batch.held_out`); "" for the study's own cycle
    cycle: str = ""
    #: the batch of an adaptive search that proposed the task (``acstudy tune``; its trial is
    #: ``sample_id``); None for a study's own tasks
    generation: int | None = None

    def on_cycle(self, key: str) -> "Task":
        """This task on the bundled cycle ``key`` instead of the study's (held-out scoring)."""
        return replace(self, task_id=held_out_task_id(self.task_id, self.preset, key), cycle=key)


def held_out_task_id(task_id: str, preset: str, key: str) -> str:
    """The id of task ``task_id`` (of ``preset``) run again on the bundled cycle ``key``:
    ``external.full-relaxed-0123`` on UDDS is ``external.udds.full-relaxed-0123``."""
    return f"{preset}.{key}.{task_id.removeprefix(preset + '.')}"
