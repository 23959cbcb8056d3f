"""Closing the loop: a DEM run -> tomograms at 5 saved times -> segmentation -> tracking -> the
densification curve and the size distribution measured on the images, against the DEM's own.

The run (tests/data/tomo_run, 300 particles, density 0.617 -> 0.645) is rendered with the voxel size
and field of view fixed in space (1.25 µm, 102^3 voxels: mean radius 8 voxels), blur 1 voxel and
noise 0.05. Densities from the images: the sphere fraction of scan 0 (the DEM's convention, see
jaxsinter.tomo.segment) and then rho0 / det A(t) of the affine fit of the tracked centres.
"""
import pathlib

import numpy as np
import pytest
from scipy import stats

from jaxsinter.io.hdf5 import read_run
from jaxsinter.tomo.meanfield import analyse, tracks_from_run
from jaxsinter.tomo.measure import interior_radii
from jaxsinter.tomo.render import render_run_frame
from jaxsinter.tomo.segment import segment
from jaxsinter.tomo.track import link_scans

RUN = pathlib.Path(__file__).parent / "data" / "tomo_run" / "run.h5"
FRAMES = [0, 2, 4, 6, 8]
VOXEL_UM = 1.25


@pytest.fixture(scope="module")
def scans():
    run = read_run(RUN)
    segs = [segment(render_run_frame(run, k, VOXEL_UM, shape=(102, 102, 102), blur_vox=1.0, noise=0.05, seed=k),
                    VOXEL_UM) for k in FRAMES]
    return run, segs


@pytest.mark.slow
def test_densification_and_sizes_from_the_images_match_the_dem(scans):
    run, segs = scans
    centres = [s.centres_um() for s in segs]
    interiors = [s.interior for s in segs]
    rho = [s.meta["sphere_fraction"] for s in segs]
    r_mean = float(np.mean(segs[0].columns["r_um"][interiors[0]]))
    tracks, links = link_scans(centres, r_mean, densities=rho, interiors=interiors)
    for lk in links:
        assert lk.n_linked >= 0.97 * lk.partner.size
    X = np.full((tracks.shape[0], len(FRAMES), 3), np.nan)
    for s in range(len(FRAMES)):
        ok = tracks[:, s] >= 0
        X[ok, s] = np.where(interiors[s][tracks[ok, s]][:, None], centres[s][tracks[ok, s]], np.nan)
    res = analyse(X, r_mean, densities=rho)
    dem = tracks_from_run(run)
    rho_dem = dem.densities[FRAMES]
    assert rho_dem[-1] - rho_dem[0] > 0.02  # the curve to reproduce
    assert np.max(np.abs(res.density_from_shrinkage - rho_dem)) <= 0.005, res.density_from_shrinkage - rho_dem
    # sizes: interior particles of scan 0 against every DEM particle
    r_img, w = interior_radii(segs[0].columns, segs[0].meta["fov_um"])
    assert r_img.size >= 100
    ks = stats.ks_2samp(r_img, run.packing.radii_m * 1e6)
    assert ks.pvalue > 0.05, ks
    assert abs(np.sum(w * r_img) / w.sum() / (run.packing.radii_m.mean() * 1e6) - 1) < 0.01
    # one metric for images and simulation: the DEM's own trajectories are affine to the same degree
    res_dem = analyse(dem.positions_um[:, FRAMES], float(dem.radii_um.mean()), rho_dem)
    assert np.allclose(res.eps_affine, res_dem.eps_affine, atol=5e-4)
    assert res.flags.sum() == 0 and res_dem.flags.sum() == 0
    assert res.rms_nonaffine_over_r.max() < 0.05 and res_dem.rms_nonaffine_over_r.max() < 0.05
