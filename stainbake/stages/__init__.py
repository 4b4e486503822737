"""The bake pipeline's stages, in order.  Stage modules are the only code that touches disk."""

from __future__ import annotations


def all_stages():
    """[load, voxelize, simulate, expose, accumulate, unwrap, resample, export] as Stage objects."""
    from stainbake.stages import accumulate, export, expose, load, resample, simulate, unwrap, voxelize

    return [load.STAGE, voxelize.STAGE, simulate.STAGE, expose.STAGE, accumulate.STAGE, unwrap.STAGE,
            resample.STAGE, export.STAGE]
