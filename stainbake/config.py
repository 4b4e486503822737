"""Scenes (what the weather does) and presets (how accurately we simulate it), from TOML.

A *scene* (``pipelines/scenes/NAME.toml``) names the effects it calls for, each with its own
parameter table, plus the look of the baked maps.  A *preset* (``pipelines/presets/NAME.toml``)
sets every resolution and count: SDF grid, particles, duration, stain grid, texture size.
Unknown tables or keys are errors that list the valid ones.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from stainbake.bake import BakeSettings, LookSettings
from stainbake.errors import ConfigError
from stainbake.params import build, param
from stainbake.sdf import VoxelizeSettings
from stainbake.effects import parse_effects
from stainbake.sim.settings import SimSettings

PIPELINES = Path(os.environ.get("STAINBAKE_PIPELINES", Path(__file__).resolve().parent.parent / "pipelines"))


@dataclass(frozen=True)
class WorldSettings:
    """How big the simulated object is: every model is scaled to this size for the simulation."""

    object_size: float = param(1.0, lo=0.05, hi=100.0, unit="m",
                               doc="largest extent of the model in the simulation (results are scale-free)")
    rain_mm: float = param(500.0, lo=0.0, hi=100000.0, unit="mm",
                           doc="exposure: millimetres of rain the asset has weathered (a temperate "
                               "climate has ~800 a year); the dirt effects integrate over it")


@dataclass(frozen=True)
class AccumulateSettings:
    """The stain volume: the grid the surface fields live on."""

    resolution: int = param(96, lo=16, hi=1024, unit="voxels",
                            doc="stain grid cells along the longest axis")
    blur: float = param(0.5, lo=0.0, hi=4.0, unit="particle spacings",
                        doc="Gaussian blur of the stain fields, in particle spacings (hides particle noise)")


@dataclass(frozen=True)
class Scene:
    name: str
    description: str
    world: WorldSettings
    effects: dict        # effect name -> its Params dataclass (only enabled effects are present)
    look: LookSettings
    source: str = ""


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    voxelize: VoxelizeSettings
    simulate: SimSettings
    accumulate: AccumulateSettings
    bake: BakeSettings
    source: str = ""


SCENE_TABLES = ("name", "description", "world", "effects", "look")
PRESET_TABLES = ("name", "description", "voxelize", "simulate", "accumulate", "bake")


def _names(kind: str) -> list[str]:
    return sorted(p.stem for p in (PIPELINES / kind).glob("*.toml"))


def list_scenes() -> list[str]:
    return _names("scenes")


def list_presets() -> list[str]:
    return _names("presets")


def _read_toml(name_or_path: str, kind: str) -> tuple[dict, Path]:
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = PIPELINES / kind / f"{name_or_path}.toml"
        if not path.exists():
            valid = ", ".join(_names(kind)) or "(none found)"
            raise ConfigError(f"unknown {kind[:-1]} {name_or_path!r}; valid {kind}: {valid}, or a path to a .toml file")
    if not path.exists():
        raise ConfigError(f"{kind[:-1]} file {path} does not exist; give an existing .toml file or a shipped name")
    if not path.is_file():
        raise ConfigError(f"{kind[:-1]} {path} is not a file; give a .toml file or a shipped name")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read {kind[:-1]} file {path} ({exc.strerror}); check its permissions") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not UTF-8 text; save the {kind[:-1]} as UTF-8 TOML") from None
    try:
        return tomllib.loads(text), path
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc}); fix the file's syntax") from None
    except RecursionError:
        raise ConfigError(f"{path}: nested too deeply to read; flatten its tables and arrays") from None


def _merge(data: dict, overrides: dict, where: str) -> None:
    """Command-line ``overrides`` ({table: {key: value}}, nested for effects) into TOML ``data``."""
    for key, value in overrides.items():
        name = f"{where}.{key}" if where else key
        if isinstance(value, dict):
            current = data.setdefault(key, {})
            if current is True:                      # ``[effects] wind = true``: a table now
                current = data[key] = {}
            if not isinstance(current, dict):
                raise ConfigError(f"{name} is {current!r}, not a table; "
                                  f"cannot set {name}.{next(iter(value), '')} on it")
            _merge(current, value, name)
        else:
            data[key] = value


def _check_tables(data: dict, valid: tuple[str, ...], where: str) -> None:
    unknown = sorted(set(data) - set(valid))
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r} in {where}; valid keys: {', '.join(valid)}")
    for key in valid:
        if key in data and key not in ("name", "description") and not isinstance(data[key], dict):
            raise ConfigError(f"{where}: {key} must be a table ([{key}]), got {data[key]!r}")


def load_scene(name_or_path: str, overrides: dict | None = None) -> Scene:
    """Read and validate a scene by shipped name or path; ``overrides`` is {table: {key: value}}
    (``effects``: {effect: {key: value}}) from the command line."""
    data, path = _read_toml(name_or_path, "scenes")
    where = f"scene {path.stem}"
    _check_tables(data, SCENE_TABLES, where)
    _merge(data, overrides or {}, "")
    _check_tables(data, SCENE_TABLES, where)
    return Scene(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        world=build(WorldSettings, data.get("world"), "world"),
        effects=parse_effects(data.get("effects", {}), "effects"),
        look=build(LookSettings, data.get("look"), "look"),
        source=str(path),
    )


def load_preset(name_or_path: str, overrides: dict | None = None) -> Preset:
    """Read and validate a preset; ``overrides`` is {table: {key: value}} from the command line."""
    data, path = _read_toml(name_or_path, "presets")
    where = f"preset {path.stem}"
    _check_tables(data, PRESET_TABLES, where)
    _merge(data, overrides or {}, "")
    _check_tables(data, PRESET_TABLES, where)
    return Preset(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        voxelize=build(VoxelizeSettings, data.get("voxelize"), "voxelize"),
        simulate=build(SimSettings, data.get("simulate"), "simulate"),
        accumulate=build(AccumulateSettings, data.get("accumulate"), "accumulate"),
        bake=build(BakeSettings, data.get("bake"), "bake"),
        source=str(path),
    )
