"""simulate: the SPH rain run over the wall field; surface ledgers on the stain grid."""

from __future__ import annotations

from stainbake.grid import GridSpec
from stainbake.params import as_dict
from stainbake.pipeline import Stage
from stainbake.sim import simulate
from stainbake.sim.result import SimResult

VERSION = 1


def surface_grid(wall_spec: GridSpec, resolution: int) -> GridSpec:
    """The stain grid: the wall grid's box with ``resolution`` cells along its longest axis."""
    lo, hi = wall_spec.lower, wall_spec.upper
    return GridSpec.around(lo, hi, resolution, pad=0.0)


def _params(job) -> dict:
    # Only enabled effects are in job.scene.effects, so a disabled effect's parameters never
    # reach this key.
    return {"settings": as_dict(job.preset.simulate),
            "effects": {name: as_dict(p) for name, p in sorted(job.scene.effects.items())},
            "surface_resolution": job.preset.accumulate.resolution,
            "seed": job.seed}


def _run(job, inputs, progress):
    wall = inputs["voxelize"]
    surface = surface_grid(wall.spec, job.preset.accumulate.resolution)
    return simulate(wall, surface, job.preset.simulate, job.scene.effects, job.seed,
                    job.device, progress)


def _encode(result: SimResult):
    return result.to_arrays()


def _decode(arrays, info):
    return SimResult.from_arrays(arrays, info)


STAGE = Stage("simulate", VERSION, ("voxelize",), _params, _run, _encode, _decode, label="simulate")
