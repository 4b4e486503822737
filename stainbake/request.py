"""One bake request: the user's options, resolved once into a validated :class:`~stainbake.job.Job`.

``Options`` is what bake and batch are asked (scene, preset, ``--set`` overrides, device, ...);
:func:`build_job` resolves it with the model into a Job, checked as a whole before any stage runs:
every table of the scene and the preset can be overridden (``--set effects.adhesion.k_w=800``,
``--set look.strength=2``, ``--set simulate.duration=1``), unknown tables and keys are one-line
errors naming the valid ones, and the rules that tie tables together are checked here, once.
Stages then see the Job only through :class:`JobView`, which lets them read what they declare.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from stainbake.errors import ConfigError, InputError

#: Tables ``--set`` may name, by where they live.
PRESET_TABLES = ("voxelize", "simulate", "accumulate", "bake")
SCENE_TABLES = ("world", "look", "effects")
MODEL_SUFFIXES = (".obj", ".ply", ".stl", ".gltf", ".glb")


@dataclass(frozen=True)
class Options:
    """What a bake is asked to do besides the model and the output folder (bake and batch)."""

    scene: str = "default"
    preset: str = "standard"
    overrides: dict = field(default_factory=dict)    # {table: {key: value}}, effects: {name: {key: value}}
    device: str | None = None
    cache_dir: str | None = None
    force: bool = False
    seed: int = 0
    up: str = "y"
    uv_mode: str = "keep"
    base_texture: str | None = None
    allow_outside_refs: bool = False
    quiet: bool = False


def valid_tables() -> str:
    return ", ".join(PRESET_TABLES + ("world", "look", "effects.<effect>"))


def parse_value(text: str):
    """A ``--set`` value as TOML (numbers, booleans, [lists], "strings"); bare words are strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sets(items: list[str]) -> dict:
    """``["simulate.duration=2", "effects.adhesion.k_w=800"]`` -> overrides; ConfigError for a
    malformed item or an unknown table (naming the valid ones)."""
    overrides: dict[str, dict] = {}
    for item in items:
        name, eq, value = item.partition("=")
        if not eq or "." not in name:
            raise ConfigError(f"--set {item!r} must look like TABLE.KEY=VALUE, e.g. simulate.duration=2.0")
        table, key = name.split(".", 1)
        if table not in PRESET_TABLES + SCENE_TABLES:
            raise ConfigError(f"--set {item!r}: unknown table {table!r}; valid tables: {valid_tables()}")
        if not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: empty key; write TABLE.KEY=VALUE")
        if table == "effects":
            effect, dot, key = key.partition(".")
            if not dot:
                raise ConfigError(f"--set {item!r}: write effects.<effect>.<key>=VALUE, "
                                  f"e.g. effects.adhesion.k_w=800")
            overrides.setdefault("effects", {}).setdefault(effect, {})[key] = parse_value(value)
        else:
            overrides.setdefault(table, {})[key] = parse_value(value)
    return overrides


def split_overrides(overrides: dict | None) -> tuple[dict, dict]:
    """(scene overrides, preset overrides); ConfigError for a table that is neither."""
    scene, preset = {}, {}
    for table, values in (overrides or {}).items():
        if table not in PRESET_TABLES + SCENE_TABLES:
            raise ConfigError(f"unknown table {table!r} in the overrides; valid tables: {valid_tables()}")
        if not isinstance(values, dict):
            raise ConfigError(f"override {table} must be a table of KEY=VALUE, got {values!r}")
        (scene if table in SCENE_TABLES else preset)[table] = values
    return scene, preset


def check_model_path(model: Path) -> None:
    if not model.exists():
        raise InputError(f"model file {model} does not exist; check the path")
    if model.is_dir():
        raise InputError(f"{model} is a folder; give a model file, or use `stainbake batch {model}`")
    if model.suffix.lower() not in MODEL_SUFFIXES:
        raise InputError(f"{model.name}: unsupported format {model.suffix or '(none)'}; "
                         f"use one of {', '.join(MODEL_SUFFIXES)}")


def build_job(model: Path, options: Options, device: str | None = None, check_budget: bool = True):
    """The validated Job of ``model`` baked with ``options`` (``device``: the resolved device,
    else ``options.device`` is resolved here)."""
    from stainbake.budget import check_memory
    from stainbake.config import load_preset, load_scene
    from stainbake.device import resolve_device
    from stainbake.job import Job

    model = Path(model)
    check_model_path(model)
    base = Path(options.base_texture) if options.base_texture else None
    if base is not None and not base.is_file():
        raise InputError(f"--base-texture {base} does not exist; check the path")
    if options.up not in ("y", "z"):
        raise ConfigError(f"--up {options.up!r}: use y or z")
    if options.uv_mode not in ("keep", "auto"):
        raise ConfigError(f"--uv {options.uv_mode!r}: use keep or auto")
    scene_over, preset_over = split_overrides(options.overrides)
    job = Job(model=model, scene=load_scene(options.scene, scene_over),
              preset=load_preset(options.preset, preset_over),
              device=device or resolve_device(options.device), seed=options.seed, up=options.up,
              uv_mode=options.uv_mode, base_texture=base,
              allow_outside_refs=options.allow_outside_refs)
    check_rules(job.scene, job.preset)
    if check_budget:
        check_memory(job)
    return job


def sdf_voxel(preset, scene) -> float:
    """Edge of an SDF voxel (m): the padded simulated object over ``voxelize.resolution``."""
    vox = preset.voxelize
    return (scene.world.object_size + 2.0 * vox.pad) / max(vox.resolution - 1, 1)


def check_rules(scene, preset) -> None:
    """Rules that tie tables together, checked once for the whole request."""
    voxel, h = sdf_voxel(preset, scene), preset.simulate.h
    if preset.voxelize.band * voxel < h:
        need = math.ceil(h / voxel)
        raise ConfigError(f"the SDF band ({preset.voxelize.band:g} voxels = {preset.voxelize.band * voxel:.3g} m) "
                          f"does not cover the SPH support h = {h:.3g} m (simulate.smoothing_ratio x "
                          f"particle_spacing); set voxelize.band >= {need}, or coarsen the particles")


# --------------------------------------------------------------------------- declared reads


class UndeclaredRead(RuntimeError):
    """A stage read a request field it did not declare (a bug: its cache key would miss it)."""


#: Read by every stage, never part of a key: where kernels run (CPU and CUDA agree to float32
#: rounding).
ALWAYS_READABLE = ("device",)


class JobView:
    """``job`` as a stage sees it: only the dotted paths in ``reads`` (and below them) can be
    read; anything else raises :class:`UndeclaredRead`.  ``seen`` collects the declared paths
    that were read (the tests check a stage's key reads all it declares)."""

    __slots__ = ("_obj", "_reads", "_prefix", "_seen")

    def __init__(self, obj, reads, prefix: str = "", seen: set | None = None):
        object.__setattr__(self, "_obj", obj)
        object.__setattr__(self, "_reads", frozenset(reads) | frozenset(ALWAYS_READABLE))
        object.__setattr__(self, "_prefix", prefix)
        object.__setattr__(self, "_seen", set() if seen is None else seen)

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        path = self._prefix + name
        for read in self._reads:
            if path == read or path.startswith(read + "."):
                self._seen.add(read)
                return getattr(self._obj, name)
        if any(read.startswith(path + ".") for read in self._reads):
            return JobView(getattr(self._obj, name), self._reads, path + ".", self._seen)
        raise UndeclaredRead(f"a stage read {path}, which it does not declare; add it to the "
                             f"stage's reads (it then enters the stage's key)")

    def __setattr__(self, name, value):
        raise AttributeError("a stage's view of the job is read-only")

    def __reduce__(self):
        return (JobView, (self._obj, self._reads, self._prefix))

    def __repr__(self) -> str:
        return f"JobView({self._prefix or 'job'}: {', '.join(sorted(self._reads))})"
