"""Segmentation of synthetic tomograms with known spheres: detection, centres, radii, bad input.

Ground truth: tests/tomo_synth.py packings (numpy relaxation, not jaxsinter.packing.generate) rendered by
jaxsinter.tomo.render with partial-volume voxels, blur sigma = 1 voxel and noise 0.05 of the
contrast, mean radius 8 voxels. "Interior" = the whole sphere at least 2 voxels (the blur's reach)
inside the stack; a particle counts as found when a non-border detection lies within R/2 of its
centre; spurious = non-border detections with no true centre within R/2.
"""
import numpy as np
import pytest

from jaxsinter.errors import InputError
from jaxsinter.tomo.io import read_particle_table, read_volume, write_volume
from jaxsinter.tomo.render import render_spheres
from jaxsinter.tomo.segment import segment

from tomo_synth import interior, match, sample

CASES = {"monodisperse": (0.0, 0.0), "polydisperse_20pc": (0.2, 0.0), "necks_10pc_overlap": (0.2, 0.10)}


def _scan(case, seed, n=120):
    poly, neck = CASES[case]
    c, r, L = sample(n, 0.55, poly, seed, mean_radius_vox=8.0, max_overlap=neck)
    shape = (int(L),) * 3
    img = render_spheres(c, r, 1.0, shape, blur_vox=1.0, noise=0.05, seed=seed)
    return c, r, shape, img, L


def _scores(case, seed):
    c, r, shape, img, L = _scan(case, seed)
    if CASES[case][1]:
        i, j = np.triu_indices(len(r), 1)
        d = c[i] - c[j]
        d -= L * np.round(d / L)  # the packing is periodic (the image is a view of one cell)
        ov = (r[i] + r[j] - np.linalg.norm(d, axis=1)) / np.minimum(r[i], r[j])
        assert 0.099 < ov.max() <= 0.1001  # the overlaps reach 10 % of the smaller radius
        assert np.mean(ov > 0.05) > 0.005  # and many contacts are well overlapped
    seg = segment(img, 1.0)
    ins = interior(c, r, shape)
    det = seg.centres_um()[seg.interior]
    m = match(c[ins], det, 0.5 * r[ins])
    f = m >= 0
    near = match(det, c, 0.5 * r.min())
    cols = {k: seg.columns[k][seg.interior][m[f]] / r[ins][f] - 1 for k in ("r_um", "r_grey_um", "r_binary_um")}
    return {"n_interior": int(ins.sum()), "found": int(f.sum()),
            "centre_err": np.linalg.norm(det[m[f]] - c[ins][f], axis=1), "radius_err": cols,
            "spurious": int((near < 0).sum()), "n_det": det.shape[0]}


def _check(scores):
    n_int = sum(s["n_interior"] for s in scores)
    found = sum(s["found"] for s in scores)
    cerr = np.concatenate([s["centre_err"] for s in scores])
    rerr = np.concatenate([s["radius_err"]["r_um"] for s in scores])
    spurious = sum(s["spurious"] for s in scores) / sum(s["n_det"] for s in scores)
    assert n_int >= 40
    assert found / n_int >= 0.98, (found, n_int)
    assert np.median(cerr) <= 0.3, np.median(cerr)
    assert np.median(np.abs(rerr)) <= 0.03, np.median(np.abs(rerr))
    assert spurious <= 0.01, spurious


@pytest.mark.parametrize("case", list(CASES))
def test_segmentation_meets_the_detection_targets(case):
    _check([_scores(case, 0)])


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_segmentation_meets_the_detection_targets_over_seeds(case):
    """Seeds 1 and 2 (with seed 0 of the fast test: three seeds per case)."""
    for seed in (1, 2):
        _check([_scores(case, seed)])


def test_neck_correction_removes_the_cap_bias():
    """Monodisperse spheres whose contacts overlap up to 20 % of R (necks a/R up to 0.6): the watershed
    cuts each sphere's caps off, so the sphere of the basin's grey volume is biased low (measured
    -1.4 %); adding the radical-plane caps back leaves < 0.3 % (measured -0.1 %)."""
    c, r, L = sample(120, 0.55, 0.0, 0, mean_radius_vox=8.0, max_overlap=0.2)
    shape = (int(L),) * 3
    img = render_spheres(c, r, 1.0, shape, blur_vox=1.0, noise=0.05, seed=0)
    seg = segment(img, 1.0)
    ins = interior(c, r, shape)
    m = match(c[ins], seg.centres_um()[seg.interior], 0.5 * r[ins])
    assert (m >= 0).mean() >= 0.98
    f = m >= 0
    err = {k: np.median(seg.columns[k][seg.interior][m[f]] / r[ins][f] - 1) for k in ("r_um", "r_grey_um")}
    assert err["r_grey_um"] < -0.008, err
    assert abs(err["r_um"]) < 0.003, err


def test_grey_volume_corrects_the_partial_volume_bias_of_the_binary_count():
    """Blur sigma = 2 voxels, R = 6 voxels: the thresholded voxel count overestimates the radius by
    several percent (Otsu sits below mid-contrast on this histogram); the grey-level volume with the
    calibrated levels (0, 1) does not."""
    c, r, L = sample(100, 0.5, 0.0, 0, mean_radius_vox=6.0)
    shape = (int(L),) * 3
    img = render_spheres(c, r, 1.0, shape, blur_vox=2.0, noise=0.05, seed=0)
    seg = segment(img, 1.0, levels=(0.0, 1.0))
    ins = interior(c, r, shape, clearance=4.0)
    m = match(c[ins], seg.centres_um()[seg.interior], 0.5 * r[ins])
    f = m >= 0
    err = {k: np.median(seg.columns[k][seg.interior][m[f]] / r[ins][f] - 1) for k in ("r_um", "r_binary_um")}
    assert f.mean() >= 0.98
    assert err["r_binary_um"] > 0.03, err
    assert abs(err["r_um"]) < 0.01, err


def test_grey_solid_fraction_is_the_rendered_volume():
    """Isolated spheres wholly inside the stack: the mean normalised grey level times the voxel count is
    the sum of the sphere volumes (partial-volume ramp and blur conserve volume)."""
    rng = np.random.default_rng(0)
    centres = np.array([[16, 16, 16], [44, 18, 20], [20, 44, 40], [45, 45, 44]], float) + rng.random((4, 3))
    radii = np.array([8.0, 9.5, 7.2, 10.0])
    img = render_spheres(centres, radii, 1.0, (64, 64, 64), blur_vox=1.0, noise=0.05, seed=1)
    seg = segment(img, 1.0)
    total = seg.meta["solid_fraction"] * 64**3
    assert abs(total / np.sum(4 / 3 * np.pi * radii**3) - 1) < 0.005
    assert seg.meta["n_particles"] == 4 and seg.meta["n_border"] == 0
    order = np.argsort(seg.columns["x_um"] + 100 * seg.columns["y_um"])
    assert np.allclose(np.sort(seg.columns["r_um"]), np.sort(radii), rtol=0.01)
    assert np.abs(seg.centres_um()[order] - centres[np.argsort(centres[:, 0] + 100 * centres[:, 1])]).max() < 0.15


def test_stack_axes_and_origin_convention(tmp_path):
    """A sphere at (x, y, z) = (41, 61, 81) µm with 2 µm voxels sits at index [z=40, y=30, x=20]
    and comes back at that centre (µm) from a TIFF and an HDF5 file."""
    img = render_spheres([[41.0, 61.0, 81.0]], [12.0], 2.0, (64, 48, 32))
    assert img.shape == (64, 48, 32)
    assert img[40, 30, 20] == img.max()
    for name in ("s.tif", "s.h5"):
        write_volume(tmp_path / name, img, voxel_um=2.0)
        back = read_volume(tmp_path / name)
        assert back.shape == (64, 48, 32) and np.allclose(back, img)
        seg = segment(back + np.random.default_rng(0).normal(0, 0.05, back.shape), 2.0)
        assert seg.meta["n_particles"] == 1
        assert np.allclose(seg.centres_um()[0], [41.0, 61.0, 81.0], atol=0.1)


def test_particle_csv_is_what_read_particle_csv_reads(tmp_path):
    from jaxsinter.packing.generate import read_particle_csv
    from jaxsinter.tomo.io import write_particle_table

    c, r, shape, img, _ = _scan("monodisperse", 0, n=40)
    seg = segment(img, 0.5)
    keep = seg.interior
    cols = {k: v[keep] for k, v in seg.columns.items()}
    path = write_particle_table(tmp_path / "p.csv", cols, seg.meta)
    pk = read_particle_csv(path)
    assert pk.n == keep.sum()
    assert np.allclose(np.sort(pk.radii_m), np.sort(cols["r_um"]) * 1e-6, rtol=1e-5)
    back, meta = read_particle_table(path)
    assert np.array_equal(back["border"], cols["border"]) and meta["voxel_um"] == 0.5
    assert np.allclose(back["volume_um3"], cols["volume_um3"], rtol=1e-5)


def test_bad_input_is_an_error_naming_it(tmp_path):
    img = _scan("monodisperse", 0, n=40)[3]
    with pytest.raises(InputError, match="volume.*3-D"):
        segment(img[0], 1.0)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="voxel_um"):
            segment(img, bad)
    with pytest.raises(InputError, match="empty segmentation"):
        segment(np.zeros((32, 32, 32)), 1.0)
    with pytest.raises(InputError, match="empty segmentation"):  # noise only: no phase thicker than 6 voxels
        segment(np.random.default_rng(0).normal(size=(32, 32, 32)), 1.0)
    with pytest.raises(InputError, match="threshold"):
        segment(img, 1.0, threshold=5.0)
    import tifffile

    tifffile.imwrite(tmp_path / "flat.tif", img[0])
    with pytest.raises(InputError, match="flat.tif.*3-D"):
        read_volume(tmp_path / "flat.tif")
    with pytest.raises(InputError, match="missing.tif"):
        read_volume(tmp_path / "missing.tif")
