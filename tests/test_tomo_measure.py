"""Images -> DEM inputs: Miles-Lantuejoul border correction, the measured powder table, and the
electrode discontinuity of a 3-D Ni image against the DEM definition (jaxsinter.mlcc.discontinuity)."""
import numpy as np
import pytest

from jaxsinter.mlcc.discontinuity import discontinuity
from jaxsinter.errors import InputError
from jaxsinter.core.particles import Packing
from jaxsinter.tomo.measure import empirical_distribution, image_discontinuity, interior_radii, miles_weights
from jaxsinter.tomo.render import render_packing


def test_miles_weights_remove_the_border_bias_of_the_interior_sample():
    """Spheres with radii uniform in [2, 14] and uniformly random centres in a big box; a 60^3 view keeps
    those wholly inside. Unweighted, the kept sample is biased to small sizes; weighted, its mean and
    quartiles match the population's within the sampling error."""
    rng = np.random.default_rng(0)
    n = 200_000
    r = rng.uniform(2, 14, n)
    c = rng.uniform(-20, 80, (n, 3))
    fov = np.array([60.0, 60.0, 60.0])
    inside = ((c - r[:, None] >= 0) & (c + r[:, None] <= fov)).all(axis=1)
    cols = {"r_um": r[inside], "border": np.zeros(inside.sum(), bool)}
    rw, w = interior_radii(cols, fov)
    _, w1 = interior_radii(cols, fov, weighted=False)
    mean_w, mean_u = np.sum(w * rw) / w.sum(), rw.mean()
    assert mean_u < 7.0  # biased: the population mean is 8
    assert abs(mean_w - 8.0) < 0.1, mean_w
    dist = empirical_distribution(rw, w)
    q = dist.sample_radii_m(50_000, np.random.default_rng(1)) * 1e6
    assert np.allclose(np.percentile(q, [25, 50, 75]), [5.0, 8.0, 11.0], atol=0.25)
    assert np.all(w1 == 1)
    assert miles_weights([31.0], fov)[0] == 0.0  # larger than the view: no room, no weight


def test_interior_radii_refuses_an_empty_sample():
    with pytest.raises(InputError, match="particles"):
        interior_radii({"r_um": np.array([5.0, 6.0]), "border": np.array([True, True])}, [60, 60, 60])


def _ni_layer(seed):
    """A periodic 64 x 64 µm electrode: Ni spheres (r 3.5-6 µm) in a 6 µm thick band between BaTiO3."""
    rng = np.random.default_rng(seed)
    n_ni, n_bt = 60, 80
    xy = rng.uniform(0, 64, (n_ni + n_bt, 2))
    z = np.concatenate([rng.uniform(13, 17, n_ni), np.where(rng.random(n_bt) < 0.5, 4.0, 26.0)])
    r = np.concatenate([rng.uniform(3.5, 6.0, n_ni), np.full(n_bt, 3.0)])
    mats = np.concatenate([np.zeros(n_ni, int), np.ones(n_bt, int)])
    pos = np.column_stack([xy, z]) * 1e-6
    return Packing(pos, r * 1e-6, np.diag([64.0, 64.0, 30.0]) * 1e-6, mats, ("Ni", "BaTiO3"))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_image_discontinuity_matches_the_dem_definition(seed):
    """The same layer measured on its blurred, noisy tomogram (1 µm voxels, BaTiO3 at 0.3 of the Ni
    contrast, Ni slices 7-24) and on the spheres: discontinuity within 0.015 (edge pixels), the same
    largest hole within 15 %."""
    pk = _ni_layer(seed)
    img = render_packing(pk, 1.0, shape=(30, 64, 64), contrast={"Ni": 1.0, "BaTiO3": 0.3}, blur_vox=1.0,
                         noise=0.05, seed=seed)
    got = image_discontinuity(img, 1.0, threshold=0.5, z_range=(7, 24))
    ref = discontinuity(pk, "Ni", n_pixels=64)
    assert 0.05 < ref.discontinuity < 0.6
    assert abs(got.discontinuity - ref.discontinuity) < 0.015, (got.discontinuity, ref.discontinuity)
    assert got.n_holes > 0
    assert abs(got.hole_areas_m2[0] / ref.hole_areas_m2[0] - 1) < 0.15
    with pytest.raises(InputError, match="z_range"):
        image_discontinuity(img, 1.0, z_range=(20, 10))
