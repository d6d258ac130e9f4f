"""The resolved configuration: plant (per preset), controller and study sections from a
configuration directory, plus the drive cycle.

A configuration directory may hold ``plant.toml``, ``mpc.toml`` and ``study.toml``; each file
overrides only the keys it names, everything else keeps the embedded defaults (the dataclass
defaults, restated in the repository's ``configs/``). Any other ``.toml`` file there is an error,
so a misspelt file name cannot be silently ignored. A user's ``plant.toml`` is laid over each
plant preset the study names (``plant/presets/``), so one file adjusts every preset alike.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import mpc as mpc_package
from mpc.parameters import MPCConfig
from plant.configuration import ConfigError, config_hash, from_mapping, load_section_file, load_toml, to_dict
from plant.drive_cycle import DriveCycle, DriveCycleError, resolve_cycle, sc03
from plant.fmu_map import THETA_MEASUREMENTS, FMUSource
from plant.parameters import PlantConfig
from plant.presets import DEFAULT_PRESET, preset_config
from study import families
from study.settings import SETPOINT_WEIGHT, StudyConfig
from study.weight_ranges import calibrated, split_sampling

SECTION_FILES = ("plant.toml", "mpc.toml", "study.toml", "controllers.toml")
#: The prediction model's keys only a speed preview reads (``horizon.speed_preview``).
PREVIEW_MODEL_KEYS = ("compressor_speed_map_vehicle_speeds_mps", "compressor_speed_map_rpm")
#: MPC keys added after studies were stored, each with the value that reproduces what came before
#: it: at that value a key stays out of the hash, so those studies' folders keep theirs.
MPC_KEYS_ABSENT_AT = {("horizon", "move_response"): "linear", ("solver", "clutch_rounding"): "threshold"}
#: Where the identified models shipped with acstudy live (``acstudy identify`` output).
SHIPPED_IDENTIFIED = Path(mpc_package.__file__).resolve().parent / "identified"


@dataclass(frozen=True)
class ResolvedConfig:
    """Everything that defines a study's results.

    ``plants`` maps each preset of ``study.presets`` to its plant configuration; ``plant`` is the
    first one (what single-run commands simulate).
    """
    plants: dict[str, PlantConfig] = field(default_factory=lambda: {DEFAULT_PRESET: PlantConfig()})
    mpc: MPCConfig = field(default_factory=MPCConfig)
    study: StudyConfig = field(default_factory=StudyConfig)
    cycle: DriveCycle = field(default_factory=sc03)
    #: preset -> its identified ``[model]`` table (``model.identified = true`` only)
    identified_models: dict[str, dict] = field(default_factory=dict)
    #: an FMU that replaces the bundled plant (``--plant fmu:PATH --plant-map MAP``); the
    #: preset's plant configuration then calibrates the controllers (baseline logic, T_ref,
    #: refrigerant) and nothing else
    plant_source: "FMUSource | None" = None
    #: family -> its parameters (``controllers.toml``: one table per controller of your own,
    #: named as a registered family or ``package.module:Class``)
    controllers: dict[str, dict] = field(default_factory=dict)
    #: where the sampled weight ranges come from (:func:`calibrated`); the ranges themselves are
    #: in ``study.sampling``, which the identity covers
    sampling_source: str = field(default="", compare=False)

    def __post_init__(self):
        # The embedded defaults load the shipped identified models, as load_config(None) does.
        if not self.identified_models:
            object.__setattr__(self, "identified_models", identified_models(self.mpc, self.plants, None))

    @property
    def plant(self) -> PlantConfig:
        return self.plants[self.study.presets[0]]

    @property
    def preset(self) -> str:
        return self.study.presets[0]

    def run_length_s(self, preset: str | None = None) -> float:
        """Seconds each run simulates (the cycle's own length unless configured)."""
        return self.cycle.run_length_s(self.plants[preset or self.preset].simulation.run_length_s)

    def short_run_warning(self) -> str | None:
        """One line if a run ends before ``study.settled_from_s`` (its settled window is empty),
        saying how its settled metrics are then reported; None otherwise."""
        lengths = {self.run_length_s(name) for name in self.plants}
        shortest = min(lengths)
        if shortest > self.study.settled_from_s:
            return None
        return (f"warning: runs last {shortest:g} s, not past study.settled_from_s = "
                f"{self.study.settled_from_s:g} s: the settled metrics (settled RMSE, air and pressure "
                "ranges) are reported as NaN (null in JSON and Parquet), seconds warm and the settled "
                "fan/AGS reversals as 0")

    def check_one_vehicle(self) -> None:
        """An FMU is one vehicle: refuse a configuration that names several presets."""
        if len(self.plants) != 1:
            raise ConfigError(f"--plant fmu:...: an FMU is one vehicle, but the study names presets "
                              f"{', '.join(self.plants)}; choose one with --preset")

    def with_plant_source(self, source: "FMUSource") -> "ResolvedConfig":
        """This configuration run on the FMU ``source`` (one preset only)."""
        self.check_one_vehicle()
        return dataclasses.replace(self, plant_source=source)

    def mpc_for(self, preset: str | None = None) -> MPCConfig:
        """The controller configuration of ``preset``: ``mpc`` with its identified model."""
        table = self.identified_models.get(preset or self.preset)
        if table is None:
            return self.mpc
        return from_mapping(MPCConfig, {"model": table}, file=f"identified model of {preset!r}", base=self.mpc)

    def _identity(self) -> dict:
        out = {"plants": {k: to_dict(v) for k, v in self.plants.items()}, "mpc": to_dict(self.mpc)}
        if self.identified_models:
            out["identified_models"] = self.identified_models
        if self.plant_source is not None:
            out["plant_source"] = self.plant_source.identity()
        if self.controllers:
            out["controllers"] = self.controllers
        return out

    def as_dict(self) -> dict:
        return {**self._identity(), "study": to_dict(self.study), "cycle": self.cycle.identity()}

    @classmethod
    def from_record(cls, record: dict, *, cycle: DriveCycle | None = None,
                    source: str = "the record") -> "ResolvedConfig":
        """The configuration of a printed or stored run again: ``record`` is :meth:`as_dict`'s
        output (``simulate --json``'s ``configuration``, ``study.json``'s ``config``). A bundled
        cycle is found by its name; another is passed as ``cycle``. Either way its content hash
        must be the recorded one.

        Raises:
            ConfigError: a record that is not a whole configuration, an FMU plant (rerun it with
                ``--plant``), or a cycle whose content differs from the recorded one.
        """
        try:
            if "plant_source" in record:
                raise ConfigError(f"{source}: ran on an FMU plant; rerun it with --plant and --plant-map")
            plants = {name: from_mapping(PlantConfig, table, file=source, prefix=f"plants.{name}.")
                      for name, table in record["plants"].items()}
            mpc = from_mapping(MPCConfig, record["mpc"], file=source, prefix="mpc.")
            study_table = record["study"]
            if "scenario_ranges" not in study_table.get("sampling", {"scenario_ranges": []}):
                # a record from before scenarios had ranges of their own: none, not today's defaults
                study_table = {**study_table, "sampling": {**study_table["sampling"], "scenario_ranges": []}}
            study = from_mapping(StudyConfig, study_table, file=source, prefix="study.")
            recorded_cycle = record["cycle"]
            drive_cycle = cycle if cycle is not None else resolve_cycle(recorded_cycle["name"])
        except (KeyError, TypeError, AttributeError) as exc:
            raise ConfigError(f"{source}: not a whole acstudy configuration (missing {exc})") from None
        except DriveCycleError as exc:
            raise ConfigError(f"{source}: cycle {recorded_cycle.get('name')!r}: {exc}; pass the cycle") from None
        if drive_cycle.sha256 != recorded_cycle.get("sha256"):
            raise ConfigError(f"{source}: cycle {drive_cycle.name} has content {drive_cycle.sha256}, the run "
                              f"had {recorded_cycle.get('sha256')}")
        return cls(plants=plants, mpc=mpc, study=study, cycle=drive_cycle,
                   identified_models=record.get("identified_models", {}),
                   controllers=controller_tables(record.get("controllers", {}), source))

    def hash(self) -> str:
        """Hash of what determines a study's results: plant (each preset) and controller
        configuration, the drive cycle's content, the study's sampling, scenarios and peers (not
        the worker count or output name, nor full-setpoint's default K_Tair, which no study task
        reads, nor how its set-point move weight counts where no scenario commands the set-point;
        a single run's record names the weights it ran with, nor the compressor-speed map where
        nothing previews the speed, nor a key added since at the value that was its behaviour before, MPC_KEYS_ABSENT_AT)."""
        identity = self._identity()
        # Every study task gives its SLMPC's K_Tair (a sample), so this default is read by none.
        identity["mpc"]["weights"].pop("k_tair_with_setpoint")
        if SETPOINT_WEIGHT not in self.study.sampled_weights():
            # Only a set-point scenario reads it: elsewhere it counts at 0, its default before
            # full-setpoint's move weight counted per K_Tair, so those studies' folders stay valid.
            identity["mpc"]["weights"]["setpoint_move_weight_reference_k_tair"] = 0.0
        for (section, key), before in MPC_KEYS_ABSENT_AT.items():
            if identity["mpc"][section][key] == before:
                identity["mpc"][section].pop(key)
        if not self.mpc.horizon.speed_preview:
            # Only a speed preview reads the compressor-speed map: without one, a study's folder
            # keeps the hash it had before identify wrote the map.
            for key in PREVIEW_MODEL_KEYS:
                identity["mpc"]["model"].pop(key)
            if "identified_models" in identity:   # copies: the configuration's own tables stay whole
                identity["identified_models"] = {
                    preset: {k: v for k, v in table.items() if k not in PREVIEW_MODEL_KEYS}
                    for preset, table in identity["identified_models"].items()}
        return config_hash({**identity, "study": self.study.result_defining(), "cycle": self.cycle.identity()})


def load_config(directory: Path | None, *, preset: str | None = None,
                cycle: str | None = None) -> ResolvedConfig:
    """Load a configuration directory (None: the embedded defaults).

    ``preset`` (the ``--preset`` option) replaces the study's preset list with that one;
    ``cycle`` (``--cycle``) replaces the study's cycle. The cycle and run length are checked here,
    so a run length past the cycle's end fails before anything runs.
    """
    files: dict[str, Path] = {}
    if directory is not None:
        directory = Path(directory)
        if not directory.is_dir():
            raise ConfigError(f"{directory}: configuration directory does not exist")
        for path in sorted(directory.glob("*.toml")):
            if path.name not in SECTION_FILES:
                raise ConfigError(f"{path}: unknown configuration file; expected one of "
                                  f"{', '.join(SECTION_FILES)}")
            files[path.name] = path
    mpc = load_section_file(MPCConfig, files["mpc.toml"]) if "mpc.toml" in files else MPCConfig()
    study_table = load_toml(files["study.toml"]) if "study.toml" in files else {}
    study_file = str(files.get("study.toml", "study.toml"))
    shared_sampling, own_ranges = split_sampling(study_table.get("sampling"), study_file)
    if "sampling" in study_table:
        study_table = {**study_table, "sampling": shared_sampling}
    study = from_mapping(StudyConfig, study_table, file=study_file) if "study.toml" in files else StudyConfig()
    if "scenario_ranges" in (shared_sampling or {}):   # the [[sampling.scenario_ranges]] form, as a record has it
        own_ranges += study.sampling.scenario_ranges
    if preset is not None:
        preset_config(preset)  # unknown name -> one-line ConfigError
        study = dataclasses.replace(study, presets=(preset,))
    study, sampling_source = calibrated(study, shared_sampling, own_ranges, directory, study_file)
    plant_table = load_toml(files["plant.toml"]) if "plant.toml" in files else {}
    plant_file = str(files.get("plant.toml", "<defaults>"))
    plants = {name: from_mapping(PlantConfig, plant_table, file=plant_file, base=preset_config(name))
              for name in study.presets}
    drive_cycle = (resolve_cycle(cycle) if cycle is not None else
                   resolve_cycle(study.cycle, named_by=f"{files.get('study.toml', 'study.toml')}: key 'cycle'"))
    # The identified table replaces [model]'s values (identified = false keeps one's own); a
    # structure set to "paper" takes none (identified tables are the structured model's).
    identified = identified_models(mpc, study.presets, directory)
    controllers = (controller_tables(load_toml(files["controllers.toml"]), str(files["controllers.toml"]))
                   if "controllers.toml" in files else {})
    resolved = ResolvedConfig(plants=plants, mpc=mpc, study=study, cycle=drive_cycle,
                              identified_models=identified, controllers=controllers,
                              sampling_source=sampling_source)
    mpc_file = str(files.get("mpc.toml", "<defaults>"))
    for name in plants:
        try:
            resolved.run_length_s(name)  # DriveCycleError if under one step or past the cycle's end
        except DriveCycleError as exc:
            if plant_table.get("simulation", {}).get("run_length_s") is None:
                raise  # the cycle itself is too short: its own message names it
            raise DriveCycleError(f"{plant_file}: {exc}") from None
        mpc_name = resolved.mpc_for(name)
        if mpc_name.model.structure == "plant" and mpc_name.horizon.discretization != "zoh":
            raise ConfigError(
                f"{mpc_file}: key 'horizon.discretization' must be 'zoh' with the structured model "
                "(model.structure = 'plant', the default; its refrigerant-side pressure is too fast "
                "for 1-s Euler steps); use 'euler' with model.structure = 'paper'")
    return resolved


def controller_tables(tables: dict, file: str) -> dict[str, dict]:
    """``controllers.toml``'s tables, each a family of your own with parameters it declares, in
    range (the built-in families take theirs from mpc.toml's weights and study.toml's peers)."""
    out = {}
    for name, table in tables.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{file}: key {name!r}: expected a table of parameters, e.g. "
                              f"[\"{name}\"] with name = value lines")
        try:
            family = families.family(name)
        except ConfigError as exc:
            raise ConfigError(f"{file}: table [{name!r}]: {exc}") from None
        if family.builder_checks_ranges:
            raise ConfigError(f"{file}: table [{name!r}] is a built-in family; its parameters come from "
                              "mpc.toml ([weights]) and study.toml ([peers]); controllers.toml is for your own")
        try:
            family.check(table)
        except ConfigError as exc:
            raise ConfigError(f"{file}: {exc}") from None
        out[name] = dict(table)
    return out


def check_plant_runs(resolved: ResolvedConfig, controller: str) -> None:
    """Refuse a controller that needs a measurement or command the FMU plant's map lacks (what a
    family needs is declared in :mod:`study.families`; the plant only says what it lacks)."""
    source = resolved.plant_source
    if source is None:
        return
    measurements, inputs = families.fmu_needs(controller)
    missing = source.unavailable(measurements)
    if missing:
        raise ConfigError(f"controller {controller!r} needs the measurement '{missing[0]}', which the plant "
                          f"map {source.plant_map.path} declares unavailable (the SLMPC predicts with theta "
                          "of eq. 8); map it to an FMU output, or run baseline, thermostat or setpoint")
    for command in inputs:
        if not source.takes_input(command):
            raise ConfigError(f"controller {controller!r} commands the displacement set-point, but the plant map "
                              f"{source.plant_map.path} maps no [inputs] {command}")


def check_plant_has_theta(resolved: ResolvedConfig, command: str) -> None:
    """Refuse a command that fits or scores the MPC's model (which reads theta, eq. 8) on an FMU
    plant whose map lacks part of theta."""
    source = resolved.plant_source
    missing = source.unavailable(THETA_MEASUREMENTS) if source is not None else []
    if missing:
        raise ConfigError(f"{command} fits or scores the MPC's prediction model on theta (eq. 8), but the "
                          f"plant map {source.plant_map.path} declares '{missing[0]}' unavailable")


def check_study_scenarios(resolved: ResolvedConfig) -> None:
    """Refuse, before a study samples or runs, scenarios its controller cannot run."""
    for scenario in resolved.study.scenarios:
        check_plant_runs(resolved, scenario)
    shifting = [s for s in resolved.study.scenarios if families.family(s).is_mpc
                and families.family(s).commands_setpoint]
    for name in resolved.plants:
        if shifting and resolved.mpc_for(name).model.structure != "plant":
            raise ConfigError(
                f"study.toml: scenario {shifting[0]!r} commands the displacement set-point, which only "
                "the structured model predicts, but mpc.toml sets model.structure = 'paper'; drop "
                f"{shifting[0]!r} from study.toml's scenarios (configs/paper/study.toml does) or use "
                "the structured model")


def identified_models(mpc: MPCConfig, presets, directory: Path | None) -> dict[str, dict]:
    """Each preset's identified ``[model]`` table, or none unless ``model.identified`` is on with
    the structured model."""
    if not (mpc.model.identified and mpc.model.structure == "plant"):
        return {}
    return {name: identified_model(directory, name) for name in presets}


def identified_model(directory: Path | None, preset: str) -> dict:
    """The ``[model]`` table identified for ``preset``: the configuration directory's
    ``identified/<preset>.toml`` if there is one, else the shipped ``mpc/identified/<preset>.toml``."""
    path = Path(directory) / "identified" / f"{preset}.toml" if directory is not None else None
    if path is None or not path.is_file():
        path = SHIPPED_IDENTIFIED / f"{preset}.toml"
    if not path.is_file():
        raise ConfigError(f"{path}: no identified model for preset {preset!r}; write one with "
                          f"`acstudy identify --preset {preset} --output <config dir>/identified` "
                          "or set model.identified = false")
    table = load_toml(path)
    unknown = sorted(set(table) - {"model"})
    if unknown or not isinstance(table.get("model"), dict):
        raise ConfigError(f"{path}: expected only a [model] table" + (f", found {unknown[0]!r}" if unknown else ""))
    model = dict(table["model"])
    if "identified" in model:
        raise ConfigError(f"{path}: key 'model.identified' does not belong in an identified model")
    from_mapping(MPCConfig, {"model": model}, file=str(path))  # bad keys or values, naming the file
    return model
