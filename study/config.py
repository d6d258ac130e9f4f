"""The resolved configuration: plant, controller and study sections from a config directory.

A configuration directory may hold ``plant.toml``, ``mpc.toml`` and ``study.toml``; each file
overrides only the keys it names, everything else keeps the embedded defaults (the dataclass
defaults, restated in the repository's ``configs/``). Any other ``.toml`` file there is an error,
so a misspelt file name cannot be silently ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mpc.parameters import MPCConfig
from plant.configuration import ConfigError, config_hash, load_section_file, to_dict
from plant.parameters import PlantConfig
from study.parameters import StudyConfig

SECTION_FILES = {"plant.toml": ("plant", PlantConfig), "mpc.toml": ("mpc", MPCConfig),
                 "study.toml": ("study", StudyConfig)}


@dataclass(frozen=True)
class ResolvedConfig:
    plant: PlantConfig = field(default_factory=PlantConfig)
    mpc: MPCConfig = field(default_factory=MPCConfig)
    study: StudyConfig = field(default_factory=StudyConfig)

    def as_dict(self) -> dict:
        return {"plant": to_dict(self.plant), "mpc": to_dict(self.mpc), "study": to_dict(self.study)}

    def hash(self) -> str:
        """Hash of what determines results: plant and controller configuration plus the
        study's sampling and scenarios (not the worker count or output name)."""
        return config_hash({"plant": to_dict(self.plant), "mpc": to_dict(self.mpc),
                            "study": self.study.result_defining()})


def load_config(directory: Path | None) -> ResolvedConfig:
    """Load a configuration directory (None: the embedded defaults)."""
    if directory is None:
        return ResolvedConfig()
    directory = Path(directory)
    if not directory.is_dir():
        raise ConfigError(f"{directory}: configuration directory does not exist")
    sections = {}
    for path in sorted(directory.glob("*.toml")):
        if path.name not in SECTION_FILES:
            raise ConfigError(f"{path}: unknown configuration file; expected one of "
                              f"{', '.join(SECTION_FILES)}")
        name, cls = SECTION_FILES[path.name]
        sections[name] = load_section_file(cls, path)
    return ResolvedConfig(**sections)
