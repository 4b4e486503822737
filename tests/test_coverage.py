"""The water's coverage (exposure.coverage): the mean fraction of a slot's surface under water is
per area, so it does not follow how much of a stain cell the surface happens to cut.  The time
*some* water touches a cell does, and is the control: on a sphere in the rain it rises with the
cell's share of surface (rings where the sphere cuts the lattice)."""

import numpy as np
import pytest
import trimesh

from stainbake.bakery import make_job, open_cache
from stainbake.exposure import coverage, particle_film, surface_area
from stainbake.grid import as_sided
from stainbake.pipeline import Pipeline
from stainbake.progress import Reporter
from stainbake.stages import all_stages
from stainbake.stain import surface_geometry


def test_coverage_is_water_per_area_over_one_particle_layer():
    film = particle_film(1000.0 * 0.01 ** 3)                     # l0 = 10 mm: 10 kg/m^2
    assert film == pytest.approx(10.0)
    wetness = np.array([0.0, 0.1, 0.2, 50.0])                   # kg s over a 2 s window
    area = np.array([1e-4, 1e-2, 2e-2, 1e-2])                   # m^2: 5 kg/m^2 on the middle two
    assert coverage(wetness, area, 2.0, film) == pytest.approx([0.0, 0.5, 0.5, 1.0])
    assert coverage(np.ones(2, np.float32), np.zeros(2, np.float32), 1.0, film).tolist() == [0.0, 0.0]


@pytest.fixture(scope="module")
def sphere_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("coverage")
    model = root / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3, radius=0.5).export(model)
    job = make_job(model, "default", "draft", None, "cpu", 0, "y", "keep", None)
    cache, _ = open_cache(str(root / "cache"), job.preset)
    pipeline = Pipeline(all_stages(), cache, Reporter(quiet=True))
    sim, wall, loaded = (pipeline.run(job, n).artifacts[n] for n in ("simulate", "voxelize", "load"))
    vertices, faces, _ = loaded.sim_mesh()
    _, reference = surface_geometry(wall, sim.spec, "cpu")
    area, _ = surface_area(vertices, faces, sim.spec, reference)
    return sim, area


def test_coverage_does_not_follow_the_cells_share_of_surface(sphere_run):
    """Expected: on the sphere's wet upper half, |corr(coverage, cell area)| < 0.25, while the
    wet time's fraction correlates > 0.4 with it (measured here: 0.90 against -0.17; on the bunny
    at standard 0.61 against -0.09)."""
    sim, area = sphere_run
    window = sim.diagnostics["window_s"]
    wet_time = as_sided(sim.fields["wet_time"], sim.spec) / window
    cover = coverage(as_sided(sim.fields["wetness"], sim.spec), area, window,
                     particle_film(sim.diagnostics["particle_mass"]))
    z = sim.spec.centres()[..., 2][None].repeat(2, axis=0)
    wet = (area > 0) & (wet_time > 0) & (z > 0.1)
    assert wet.sum() > 200
    share = area[wet] / sim.spec.voxel_size ** 2
    touched = np.corrcoef(wet_time[wet], share)[0, 1]
    per_area = np.corrcoef(cover[wet], share)[0, 1]
    print("corr with the cell's share of surface: wet time", touched, "coverage", per_area)
    assert touched > 0.4, touched
    assert abs(per_area) < 0.25, per_area
