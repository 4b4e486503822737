"""A bake job: everything one bake reads, resolved and validated before any stage runs
(:func:`stainbake.request.build_job` makes it; stages read it through a
:class:`~stainbake.request.JobView` of the fields they declare)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from stainbake.config import Preset, Scene


@dataclass(frozen=True)
class Job:
    """One model baked with one scene and preset.

    model: the input file; up: 'y' or 'z' (the model's up axis; rain falls along -up);
    uv_mode: 'keep' (use the model's UVs where present) or 'auto' (xatlas for every part);
    base_texture: albedo image for a model with UVs but no material texture;
    allow_outside_refs: honour files the model references outside its folder.
    """

    model: Path
    scene: Scene
    preset: Preset
    device: str
    seed: int = 0
    up: str = "y"
    uv_mode: str = "keep"
    base_texture: Path | None = None
    allow_outside_refs: bool = False
