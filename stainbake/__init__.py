"""stainbake: age 3D assets with physically simulated rain stains.

The pipeline (each stage cached on disk): load -> voxelize (SDF + normals) -> simulate (SPH rain,
NVIDIA Warp) -> accumulate (stain volume) -> unwrap (UVs) -> resample (texel maps) -> export (glTF).
Entry points: :func:`stainbake.bakery.bake` (one model) and the ``stainbake`` command.
"""

from __future__ import annotations

__version__ = "0.1.0"
__all__ = ["__version__"]
