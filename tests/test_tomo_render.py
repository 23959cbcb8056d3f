"""Synthetic tomograms of periodic packings: volume, periodic images, contrast, bad input."""
import pathlib

import numpy as np
import pytest

from jaxsinter.errors import InputError
from jaxsinter.io.packing_file import load_packing
from jaxsinter.tomo.render import render_packing, render_spheres

RUN = pathlib.Path(__file__).parent / "data" / "tomo_run" / "run.h5"


def test_periodic_packing_image_has_the_packing_density_and_repeats_with_the_cell():
    """The initial packing of the stored run (cell 128.06 µm, overlaps <= 0.8 % of R) rendered over
    its cell with 2.0009 µm voxels (64 a side): the mean grey level is the relative density (lenses
    are negligible at these overlaps), with or without blur; a window moved by one cell vector is
    the same image."""
    pk = load_packing(RUN)
    L = pk.cell_m[0, 0] * 1e6
    v = L / 64
    sharp = render_packing(pk, v, blur_vox=0.0, noise=0.0)
    blurred = render_packing(pk, v, blur_vox=1.0, noise=0.0)
    assert sharp.shape == (64, 64, 64)
    assert abs(sharp.mean() - pk.relative_density) < 2e-3, (sharp.mean(), pk.relative_density)
    assert abs(blurred.mean() - sharp.mean()) < 2e-4
    moved = render_packing(pk, v, blur_vox=1.0, noise=0.0, origin_um=(L, 0.0, -L))
    assert np.abs(moved - blurred).max() < 1e-5


def test_contrast_per_material_and_noise_level():
    c = np.array([[16.0, 16.0, 16.0], [40.0, 40.0, 40.0]])
    img = render_spheres(c, [8.0, 8.0], 1.0, (56, 56, 56), materials=[0, 1], contrast=[1.0, 0.4])
    assert img[16, 16, 16] == pytest.approx(1.0) and img[40, 40, 40] == pytest.approx(0.4)
    noisy = render_spheres(c, [8.0, 8.0], 1.0, (56, 56, 56), materials=[0, 1], contrast=[1.0, 0.4], noise=0.05)
    assert np.std((noisy - img)[:4]) == pytest.approx(0.05, rel=0.05)
    with pytest.raises(InputError, match="materials"):
        render_spheres(c, [8.0, 8.0], 1.0, (56, 56, 56), materials=[0, 2], contrast=[1.0, 0.4])
    with pytest.raises(InputError, match="voxel_um"):
        render_spheres(c, [8.0, 8.0], 0.0, (56, 56, 56))
    with pytest.raises(InputError, match="radii_um"):
        render_spheres(c, [8.0, -1.0], 1.0, (56, 56, 56))
    with pytest.raises(InputError, match="contrast"):
        render_packing(load_packing(RUN), 2.0, contrast={"Ni": 1.0})
