"""Named plant variants shipped with the package: TOML overlays on the embedded defaults.

Each preset is ``plant/presets/<name>.toml``, a plant table that names only what differs from
the defaults, every value with a comment giving its physical source. None is tuned to reproduce
the paper's figures; where they differ from the paper, the measurement says so.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable

from plant.configuration import ConfigError, did_you_mean, from_mapping, load_toml
from plant.parameters import PlantConfig

PRESETS: dict[str, str] = {
    "external": "externally controlled compressor holding the evaporator outlet air at T_ref (the embedded defaults)",
    "mechanical": "mechanically controlled compressor holding suction pressure, evaporator air floating with load, frost switch on",
    "paper-baseline": "mechanical plus the baseline fan/AGS logic the paper describes for GT-Suite: fan at full speed with the A/C on, AGS open",
}
DEFAULT_PRESET = "external"


def preset_file(name: str) -> Traversable:
    """The shipped TOML overlay of preset ``name``; an unknown name is a :class:`ConfigError`."""
    if name not in PRESETS:
        raise ConfigError(f"unknown plant preset {name!r}; expected one of {', '.join(PRESETS)}"
                          + did_you_mean(name, PRESETS))
    return resources.files("plant") / "presets" / f"{name}.toml"


def preset_table(name: str) -> dict:
    """The preset's plant overlay as parsed TOML (an empty table for ``external``)."""
    with resources.as_file(preset_file(name)) as path:
        return load_toml(path)


def preset_config(name: str) -> PlantConfig:
    """The embedded plant defaults with preset ``name``'s overlay applied and validated."""
    return from_mapping(PlantConfig, preset_table(name), file=str(preset_file(name)))
