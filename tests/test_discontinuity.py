"""Discontinuity metric against analytic coverage and hole areas (docs/physics.md §6.2)."""
import numpy as np
import pytest

from jaxsinter.mlcc.discontinuity import discontinuity, discontinuity_from_arrays, periodic_label, rasterise_discs
from jaxsinter.errors import InputError
from jaxsinter.core.particles import Packing

L = 1e-6  # lattice spacing (m)


def square_lattice(n, r, cell=None, z=0.5e-6, offset=(0.0, 0.0)):
    g = (np.arange(n) + 0.5) * L
    X, Y = np.meshgrid(g, g, indexing="ij")
    pos = np.stack([X.ravel() + offset[0], Y.ravel() + offset[1], np.full(X.size, z)], axis=1)
    H = cell if cell is not None else np.diag([n * L, n * L, 2 * L])
    return pos, np.full(pos.shape[0], r), H


@pytest.mark.parametrize("r_frac", [0.2, 0.35, 0.45])
def test_square_lattice_coverage_is_pi_r2_over_a2(r_frac):
    pos, r, H = square_lattice(4, r_frac * L)
    res = discontinuity_from_arrays(pos, r, H, np.ones(len(r), bool), n_pixels=800)
    expected = 1.0 - np.pi * r_frac**2
    assert abs(res.discontinuity - expected) < 2e-3
    # the gaps between non-touching discs form one connected periodic region
    assert res.n_holes == 1
    assert abs(res.hole_areas_m2.sum() - expected * (4 * L) ** 2) < 3e-3 * (4 * L) ** 2


def test_overlapping_discs_count_union_not_sum():
    # r > L/sqrt(2): discs cover the whole plane
    pos, r, H = square_lattice(3, 0.75 * L)
    res = discontinuity_from_arrays(pos, r, H, np.ones(len(r), bool), n_pixels=300)
    assert res.discontinuity == 0.0 and res.n_holes == 0
    # L/2 < r < L/sqrt(2): isolated square-ish holes, one per lattice cell, known area
    rr = 0.6 * L
    pos, r, H = square_lattice(3, rr)
    res = discontinuity_from_arrays(pos, r, H, np.ones(len(r), bool), n_pixels=900)
    # area of the unit cell covered by 4 quarter discs of radius rr overlapping pairwise
    h = 0.5 * L
    lens = 2 * (rr**2 * np.arccos(h / rr) - h * np.sqrt(rr**2 - h**2))  # overlap of two discs at distance L
    covered = np.pi * rr**2 - 4 * lens / 2  # per cell: one disc minus half of each of its 4 lens overlaps
    expected_hole = L**2 - covered
    assert res.n_holes == 9
    assert np.allclose(res.hole_areas_m2, expected_hole, rtol=0.03)


def test_single_hole_of_known_area_across_periodic_corner():
    # a dense lattice (full coverage) with one missing disc at the cell corner: the hole
    # straddles both periodic boundaries and must be counted once
    rr = 0.75 * L
    pos, r, H = square_lattice(4, rr, offset=(-0.5 * L, -0.5 * L))  # centres on the cell corners' lattice
    keep = ~((np.isclose(pos[:, 0], 0.0)) & (np.isclose(pos[:, 1], 0.0)))
    # 8-connectivity: the hole ends in cusps between two discs, which a 4-connected raster
    # breaks into single stray pixels
    res = discontinuity_from_arrays(pos[keep], r[keep], H, np.ones(keep.sum(), bool), n_pixels=800,
                                    connectivity=2)
    # hole = points within... uncovered by the 8 neighbours: area by brute Monte Carlo on a fine grid
    g = (np.arange(2000) + 0.5) / 2000 * 2 * L - L
    X, Y = np.meshgrid(g, g, indexing="ij")
    cov = np.zeros_like(X, bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx == dy == 0:
                continue
            cov |= (X - dx * L) ** 2 + (Y - dy * L) ** 2 <= rr**2
    expected = (~cov).mean() * (2 * L) ** 2
    assert res.n_holes == 1
    assert res.hole_areas_m2[0] == pytest.approx(expected, rel=0.02)
    assert res.discontinuity == pytest.approx(expected / (4 * L) ** 2, rel=0.02)
    # without the periodic merge the corner hole would be split into 4
    lab, n = periodic_label(~res_raster(pos[keep], r[keep], H), connectivity=2)
    assert n == 1


def res_raster(pos, r, H):
    return rasterise_discs(pos[:, :2], r, H[:2, :2], (400, 400))


def test_sheared_cell_matches_rectangular_equivalent():
    # a sheared in-plane cell tiling the same lattice of discs gives the same coverage
    rr = 0.3 * L
    pos, r, H = square_lattice(4, rr)
    Hs = H.copy()
    Hs[0, 1] = 1 * L  # a2 = (L, 4L): same lattice (shift by one lattice spacing)
    a = discontinuity_from_arrays(pos, r, H, np.ones(len(r), bool), n_pixels=600)
    b = discontinuity_from_arrays(pos, r, Hs, np.ones(len(r), bool), n_pixels=600)
    assert abs(a.discontinuity - b.discontinuity) < 2e-3
    assert abs(b.discontinuity - (1 - np.pi * 0.09)) < 3e-3


def test_only_ni_projects_and_resolution_converges():
    pos, r, H = square_lattice(4, 0.4 * L)
    mats = np.zeros(len(r), int)
    mats[::2] = 1  # half of them BaTiO3
    p = Packing(pos, r, H, mats, ("Ni", "BaTiO3"))
    res = discontinuity(p, "Ni", n_pixels=800)
    assert res.discontinuity == pytest.approx(1 - 0.5 * np.pi * 0.16, abs=2e-3)
    coarse = discontinuity(p, "Ni", n_pixels=60).discontinuity
    fine = discontinuity(p, "Ni", pixel_size_m=L / 400).discontinuity
    assert abs(fine - res.discontinuity) < 1e-3
    assert abs(coarse - res.discontinuity) < 2e-2
    with pytest.raises(InputError):
        discontinuity(p, "Cu")
