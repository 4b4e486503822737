"""Composing the step kernels of one effect set from the SPH core and the effects' hooks.

:func:`kernels_for` gathers the hooks (:meth:`stainbake.effects.base.Effect.kernel_pieces`) of
the enabled effects in registry order and builds, once per set and process, the combined effect
struct (a field per effect with a ``State``) and the kernels of :func:`stainbake.kernels.sph.make_kernels`
in a Warp module named after the set.  A disabled effect contributes no field, no hook and so
no code.
"""

from __future__ import annotations

import functools

import warp as wp

from stainbake.effects import REGISTRY
from stainbake.kernels import sph


@wp.struct
class NoEffects:
    """The effect struct of a set with no device state."""

    unused: int


def effect_struct(names: tuple[str, ...]):
    """A wp.struct type with one field per named effect that has a State (field = name)."""
    fields = {n: REGISTRY[n].State for n in names if REGISTRY[n].State is not None}
    if not fields:
        return NoEffects
    cls = type("Effects_" + "_".join(fields), (), {"__annotations__": fields,
                                                   "__doc__": "device state of: " + ", ".join(fields)})
    return wp.struct(cls)


@functools.lru_cache(maxsize=None)
def kernels_for(effects: frozenset) -> dict:
    """{"emit", "density", "forces", "exchange" (or None), "finish", "Effects" (the struct type),
    "module"} for the enabled effect names ``effects``."""
    names = tuple(n for n in REGISTRY if n in effects)
    hooks: dict[str, list] = {}
    for name in names:
        for hook, func in REGISTRY[name].kernel_pieces(effects).items():
            hooks.setdefault(hook, []).append(func)
    module = "stainbake_sim_" + "_".join(sorted(effects))
    Effects = effect_struct(names)
    kernels = sph.make_kernels(module, Effects, {k: tuple(v) for k, v in hooks.items()})
    return dict(kernels, Effects=Effects, module=module)
