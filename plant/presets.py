"""Plant presets shipped with acstudy: named overlays of the default plant configuration.

A preset is a TOML file in ``plant/presets/`` whose keys override the embedded defaults exactly
as a user's ``plant.toml`` does (and a user's ``plant.toml`` then overrides the preset). Every
value in a preset keeps a physical source; none is tuned to hit the paper's figures.
"""

from __future__ import annotations

from importlib import resources

from plant.configuration import ConfigError, from_mapping, load_toml
from plant.parameters import PlantConfig

#: Preset name -> what it is.
PRESETS = {
    "external": "externally controlled variable-displacement compressor, PI on outlet air at T_ref (the default)",
}
DEFAULT_PRESET = "external"


def _check(name: str) -> None:
    if name not in PRESETS:
        raise ConfigError(f"--preset {name!r}: unknown plant preset; expected one of "
                          f"{', '.join(PRESETS)}")


def preset_table(name: str) -> dict:
    """The preset's overlay as a parsed TOML table."""
    _check(name)
    with resources.as_file(resources.files("plant") / "presets" / f"{name}.toml") as path:
        return load_toml(path)


def preset_config(name: str) -> PlantConfig:
    """The plant configuration of preset ``name`` (defaults overridden by its overlay)."""
    table = preset_table(name)
    return from_mapping(PlantConfig, table, file=f"plant/presets/{name}.toml")
