"""Shared fixtures: small meshes made on the fly, the shared assets folder, CUDA detection."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
ASSETS = Path(os.environ.get("STAINBAKE_ASSETS", ROOT.parent / "shared" / "assets"))
SAMPLES = ROOT / "sample_meshes"

#: The Warp device device-dependent tests run on: "cpu" unless STAINBAKE_TEST_DEVICE says
#: otherwise (e.g. STAINBAKE_TEST_DEVICE=cuda:0 make test on a GPU machine).
TEST_DEVICE = os.environ.get("STAINBAKE_TEST_DEVICE", "cpu")

#: A bake small enough for CI: the draft preset with fewer particles and a shorter rain.
TINY = ["--preset", "draft", "--set", "simulate.duration=0.4", "--set", "simulate.spinup_max=0.4", "--set", "simulate.particle_spacing=0.03",
        "--set", "bake.texture_size=128",
        "--set", "voxelize.resolution=48", "--set", "accumulate.resolution=40", "--device", TEST_DEVICE,
        "--quiet"]


def asset(relative: str) -> Path:
    """A file under ../shared/assets, or skip the test when the folder is absent."""
    path = ASSETS / relative
    if not path.exists():
        pytest.skip(f"shared asset {relative} not available")
    return path


def ledge_tower(path: Path) -> Path:
    """A y-up pillar (0.4 x 1.0 x 0.4) with a wide thin slab (a ledge and an overhang) at 70 %."""
    import trimesh

    pillar = trimesh.creation.box(extents=(0.4, 1.0, 0.4))
    pillar.apply_translation((0, 0.5, 0))
    slab = trimesh.creation.box(extents=(0.8, 0.06, 0.8))
    slab.apply_translation((0, 0.7, 0))
    mesh = trimesh.util.concatenate([pillar, slab])
    mesh.export(path)
    return path


@pytest.fixture(scope="session")
def cuda_device():
    import warp as wp

    wp.init()
    if not wp.is_cuda_available():
        pytest.skip("needs a CUDA device")
    return "cuda:0"


@pytest.fixture
def rng():
    return np.random.default_rng(1234)



@pytest.fixture(scope="session")
def device():
    """The device for simulation and SDF tests (see TEST_DEVICE); skips if CUDA is asked for
    but absent."""
    if TEST_DEVICE.startswith("cuda"):
        import warp as wp

        wp.init()
        if not wp.is_cuda_available():
            pytest.skip(f"STAINBAKE_TEST_DEVICE={TEST_DEVICE} but no CUDA device")
    return TEST_DEVICE


def gradient_volume(model, cells: int = 24):
    """A stain volume over the model with dirt growing downwards and wetness along +x
    (for map tests that need known, smooth stain values)."""
    from stainbake.grid import GridSpec
    from stainbake.stain import StainVolume

    points = np.concatenate([model.sim_vertices(p) for p in model.parts])
    spec = GridSpec.around(points.min(axis=0), points.max(axis=0), cells, pad=0.05)
    c = spec.centres()
    return StainVolume(spec, {"dirt": np.clip(0.5 - c[..., 2], 0, 1).astype(np.float32),
                              "wetness": np.clip(c[..., 0] + 0.5, 0, 1).astype(np.float32)})
