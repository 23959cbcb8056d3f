"""Tracking between scans (mean-field predictor + gated assignment) and the mean-field analysis,
on point sets whose true pairing, shrinkage and non-affine field are imposed."""
import numpy as np
import pytest

from jaxsinter.errors import InputError
from jaxsinter.tomo.meanfield import analyse
from jaxsinter.tomo.track import link, link_scans

from tomo_synth import relaxed_spheres

R_MEAN = 8.0  # µm (1 µm voxels: mean radius 8 voxels)


def _scan_pair(seed, *, shrink=0.10, nonaffine_rms=0.3, noise=0.05, drop=0.03, extra=0.02, region=None):
    """Scan a: a packing's centres (µm). Scan b: 10 % linear shrinkage about an off-centre point,
    a random non-affine field (RMS ``nonaffine_rms`` R), localisation noise, some particles gone,
    some new, rows shuffled. Returns (xa, xb, truth partner of each a (-1 dropped), densities)."""
    rng = np.random.default_rng(1000 + seed)
    x, r, L = relaxed_spheres(400, 0.55, 0.2, seed)
    xa = x * R_MEAN
    c = xa.mean(axis=0) + rng.normal(0, 2 * R_MEAN, 3)
    u = rng.normal(0, nonaffine_rms * R_MEAN / np.sqrt(3), xa.shape)
    if region is not None:  # rearrangement: a random displacement of fixed size inside a sphere
        centre, radius, size = region
        inside = np.linalg.norm(xa - centre, axis=1) < radius * R_MEAN
        d = rng.normal(size=(inside.sum(), 3))
        u[inside] += size * R_MEAN * d / np.linalg.norm(d, axis=1)[:, None]
    xb_true = c + (1 - shrink) * (xa - c) + u + rng.normal(0, noise * R_MEAN / np.sqrt(3), xa.shape)
    keep = rng.random(xa.shape[0]) >= drop
    new = rng.random((int(extra * xa.shape[0]), 3)) * L * R_MEAN * (1 - shrink)
    xb = np.vstack([xb_true[keep], new])
    perm = rng.permutation(xb.shape[0])
    xb = xb[perm]
    inv = np.argsort(perm)
    truth = np.full(xa.shape[0], -1)
    truth[keep] = inv[: keep.sum()]
    rho_a = 0.55
    return xa, xb, truth, (rho_a, rho_a / (1 - shrink) ** 3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracking_pairs_99_percent_under_shrinkage_and_nonaffine_noise(seed):
    xa, xb, truth, (ra, rb) = _scan_pair(seed)
    lk = link(xa, xb, r_mean_um=R_MEAN, rho_a=ra, rho_b=rb)
    both = truth >= 0
    correct = (lk.partner[both] == truth[both]).mean()
    assert correct >= 0.99, correct
    # nothing is silently dropped: every particle gone from scan b is reported lost or linked to a new one
    gone = ~both
    n_real_b = both.sum()
    assert np.all((lk.partner[gone] == -1) | (lk.partner[gone] >= n_real_b) | ~np.isin(lk.partner[gone], truth)), \
        "a vanished particle was linked to another real particle"
    assert set(lk.lost) == set(np.flatnonzero(lk.partner < 0))
    assert lk.new.size == xb.shape[0] - lk.n_linked
    assert abs(lk.scale - 0.9) < 1e-12


def test_plain_nearest_neighbour_fails_without_the_mean_field_predictor():
    """The predictor is what makes the pairing work: with scale 1 and no affine refinement a sample
    only ~7 diameters across already loses far more than 1 % of its pairs (measured: 57 %)."""
    xa, xb, truth, _ = _scan_pair(0)
    both = truth >= 0
    try:
        plain = link(xa, xb, r_mean_um=R_MEAN, refine=0)
        correct = (plain.partner[both] == truth[both]).mean()
    except InputError:  # no overlap at all within the gate is also a failure to pair
        correct = 0.0
    assert correct < 0.8, correct


def _analysis(seed, gate=0.8, **kw):
    xa, xb, truth, rho = _scan_pair(seed, drop=0.0, extra=0.0, **kw)
    tracks, links = link_scans([xa, xb], R_MEAN, densities=rho, gate=gate)
    assert links[0].n_linked >= 0.99 * xa.shape[0]  # a rearranging particle may leave the gate: lost
    X = np.full((tracks.shape[0], 2, 3), np.nan)
    for s, pts in enumerate((xa, xb)):
        ok = tracks[:, s] >= 0
        X[ok, s] = pts[tracks[ok, s]]
    return xa, analyse(X, R_MEAN, densities=rho)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_uniform_shrinkage_flags_nothing_and_eps_is_recovered(seed):
    xa, res = _analysis(seed, nonaffine_rms=0.0)
    assert res.flags.sum() == 0
    assert abs(res.eps_affine[1] - 0.10) < 2e-3, res.eps_affine
    assert abs(res.density_from_shrinkage[1] - 0.55 / 0.9**3) < 2e-3
    assert res.rms_nonaffine_over_r[1] < 0.08  # the 0.05 R localisation noise


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_imposed_rearrangement_region_is_flagged(seed):
    """Inside a sphere of 3.5 R every particle moves 0.8 R in a random direction relative to its
    neighbours (a rearrangement), on top of the random 0.3 R field everywhere: the particles deeper
    than 1 R inside the region are flagged (>= 80 %), none beyond one neighbour shell outside it."""
    rng = np.random.default_rng(seed)
    _, _, L = relaxed_spheres(400, 0.55, 0.2, seed)
    centre = (0.5 + 0.05 * rng.standard_normal(3)) * L * R_MEAN
    xa, res = _analysis(seed, region=(centre, 3.5, 0.8), gate=1.5)
    dist = np.linalg.norm(xa - centre, axis=1) / R_MEAN
    flagged = res.flags[:, 1][: xa.shape[0]]
    inner, outer = dist < 2.5, dist > 3.5 + 2.5
    assert inner.sum() >= 5
    assert flagged[inner].mean() >= 0.8, flagged[inner].mean()
    assert not flagged[outer].any(), np.flatnonzero(flagged & outer)


def test_scans_with_no_overlap_are_an_error_naming_them():
    xa, xb, _, rho = _scan_pair(0)
    other, _, _, _ = _scan_pair(5)  # another sample: some centres fall in the gate by chance
    with pytest.raises(InputError, match="scan 0 -> scan 1.*no overlap"):
        link_scans([xa, other], R_MEAN, densities=rho)
    shifted = link(xa, xb + 50 * R_MEAN, r_mean_um=R_MEAN, rho_a=rho[0], rho_b=rho[1])  # same sample, moved
    assert shifted.n_linked > 0.95 * xa.shape[0]
    with pytest.raises(InputError, match="scan a"):
        link(np.zeros((0, 3)), xb, r_mean_um=R_MEAN)
    with pytest.raises(InputError, match="gate"):
        link(xa, xb, r_mean_um=R_MEAN, gate=0.0)


def test_ambiguous_links_are_reported():
    """A particle of scan a with two candidates in scan b at 0.3 and 0.4 R from its prediction is linked
    to the nearer one and reported ambiguous; the others, with one candidate each, are not."""
    xa, _, _, _ = _scan_pair(0)
    xb = xa.copy()
    xb[0] += [0.3 * R_MEAN, 0, 0]
    xb = np.vstack([xb, xa[0] - [0.4 * R_MEAN, 0, 0]])
    lk = link(xa, xb, r_mean_um=R_MEAN, refine=0)
    assert lk.partner[0] == 0 and lk.ambiguous[0]
    assert lk.ambiguous.sum() == 1
    assert list(lk.new) == [xa.shape[0]]
