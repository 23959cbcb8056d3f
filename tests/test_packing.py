"""Packing generation: density, overlaps, isotropy, coordination, reproducibility, variants.

Coordination reference: frictionless soft spheres jam isostatically at Z = 6 (phi_J ~ 0.64,
O'Hern et al., PRE 68, 011306, 2003); adhesive/frictional loose packings carry fewer
contacts (Z ~ 4-5 near 0.55-0.58). With ~0.5 % overlaps at 0.62 we accept 5 <= Z <= 7.
"""
import numpy as np
import pytest
from scipy import stats

from jaxsinter.packing import compaction
from jaxsinter.errors import InputError
from jaxsinter.io.packing_file import load_packing
from jaxsinter.cli.pack import main as pack_main
from jaxsinter.packing.generate import (MAX_OVERLAP_FRACTION, generate_mlcc_layer, generate_packing,
                               generate_porous_packing, packing_stats, read_particle_csv)
from jaxsinter.core.size_distribution import SizeDistribution

DIST = SizeDistribution.lognormal(20.0, 0.25, "diameter", truncate_um=(8.0, 50.0))
N_FAST = 500


@pytest.fixture(scope="module")
def fast_packing():
    return generate_packing(DIST, n=N_FAST, relative_density=0.62, seed=3)


def _check_regular(p, n, target):
    st = packing_stats(p)
    assert p.n == n
    assert abs(p.relative_density - target) < 0.003
    assert st.max_overlap_fraction < 0.1  # well below MAX_OVERLAP_FRACTION = 0.2
    assert 0.0035 < st.mean_overlap_fraction < 0.0065  # target 0.005
    assert np.all(np.abs(np.array(st.fabric_eigenvalues) - 1 / 3) < 0.1 / 3)
    assert 5.0 <= st.coordination <= 7.0
    return st


def test_fast_packing(fast_packing):
    p = fast_packing
    _check_regular(p, N_FAST, 0.62)
    assert p.material_names == ("Cu",)
    assert np.allclose(p.cell_m, np.eye(3) * p.cell_m[0, 0])  # cubic
    # radii come from the distribution (diameter in µm)
    assert stats.kstest(2e6 * p.radii_m, DIST.cdf).pvalue > 0.01


def test_seed_reproducible(fast_packing):
    compiled = compaction._relax_chunk._cache_size()
    again = generate_packing(DIST, n=N_FAST, relative_density=0.62, seed=3)
    assert np.array_equal(again.positions_m, fast_packing.positions_m)
    assert np.array_equal(again.radii_m, fast_packing.radii_m)
    other = generate_packing(DIST, n=N_FAST, relative_density=0.62, seed=4)
    assert not np.allclose(other.radii_m, fast_packing.radii_m)
    # one compilation per (N, list capacity class): new packings of this N reuse the code
    assert compaction._relax_chunk._cache_size() == compiled


@pytest.mark.slow
def test_full_packing_4000():
    p = generate_packing(DIST, n=4000, relative_density=0.62, seed=0)
    _check_regular(p, 4000, 0.62)
    ref = DIST.sample(4000, np.random.default_rng(12345))
    assert stats.ks_2samp(2e6 * p.radii_m, ref).pvalue > 0.01


def test_cell_size_input():
    p = generate_packing(DIST, cell_size_um=180.0, relative_density=0.58, seed=1)
    expect = 0.58 * 180.0**3 / DIST.mean_volume_um3()
    assert abs(p.n - expect) < 0.1 * expect
    assert abs(p.relative_density - 0.58) < 0.003


def test_porous():
    powder = SizeDistribution.lognormal(30.0, 0.3, "diameter", truncate_um=(10.0, 63.0))
    salt = SizeDistribution.uniform(40.0, 63.0, "diameter")
    metal, rep = generate_porous_packing(powder, salt, 0.10, n_powder=700, relative_density=0.6, seed=2)
    assert abs(rep.total_relative_density - 0.6) < 0.003
    assert abs(metal.relative_density - 0.6 * (1 - 0.10)) < 0.01
    assert metal.relative_density == pytest.approx(rep.predicted_metal_relative_density)
    assert metal.material_names == ("Cu",) and metal.n == 700
    # the largest empty sphere at each former centre has about the former's radius
    s_m = np.linalg.solve(metal.cell_m, metal.positions_m.T).T
    for c, rf in zip(rep.former_centres_m, rep.former_radii_m):
        ds = s_m - np.linalg.solve(metal.cell_m, c)
        ds -= np.round(ds)
        gap = np.min(np.linalg.norm(ds @ metal.cell_m.T, axis=1) - metal.radii_m)
        assert 0.9 * rf < gap <= 1.0 * rf + 1e-12
    assert np.all(2e6 * rep.former_radii_m >= 40.0) and np.all(2e6 * rep.former_radii_m <= 63.0)


def _mlcc(additive):
    ni = SizeDistribution.lognormal(0.3, 0.2, "diameter", truncate_um=(0.15, 0.5))
    bt = SizeDistribution.uniform(0.15, 0.25, "diameter")
    add = SizeDistribution.uniform(0.08, 0.12, "diameter") if additive else None
    return generate_mlcc_layer(ni, bt, ni_thickness_um=0.9, bt_thickness_um=0.8,
                               bt_additive_volume_fraction=0.1 if additive else 0.0, additive_dist=add,
                               lateral_size_um=2.5 if not additive else 2.0, relative_density=0.6, seed=0)


def _layer_share(z, r, in_layer, lz, dz):
    """(slab centres, the layer's share of the solid volume in z slabs of width dz) (m, periodic z).

    Exact sphere-slab volumes pi * [R^2 u - u^3 / 3] summed over the particles and their z images.
    """
    edges = np.arange(0.0, lz + 0.5 * dz, dz)

    def slab_volumes(zc, rc):
        v = np.zeros(edges.size - 1)
        for shift in (-lz, 0.0, lz):
            lo = np.clip(edges[:-1, None] - (zc + shift), -rc, rc)
            hi = np.clip(edges[1:, None] - (zc + shift), -rc, rc)
            v += np.pi * np.sum(rc**2 * (hi - lo) - (hi**3 - lo**3) / 3.0, axis=1)
        return v

    v_layer = slab_volumes(z[in_layer], r[in_layer])
    return 0.5 * (edges[:-1] + edges[1:]), v_layer / (v_layer + slab_volumes(z[~in_layer], r[~in_layer]))


def _check_mlcc(p, rep, fa):
    assert p.material_names == ("Ni", "BaTiO3")
    assert abs(p.relative_density - 0.6) < 0.003
    # geometric layer thickness from the positions: the band where the Ni layer holds more
    # than half of the solid is one contiguous band, 0.9 µm wide (BT: the rest of the cell, 0.8 µm)
    lz, dz = p.cell_m[2, 2], 0.01e-6
    zc, share = _layer_share(np.mod(p.positions_m[:, 2], lz), p.radii_m, rep.layer_index == 1, lz, dz)
    band = share > 0.5
    assert np.count_nonzero(np.diff(band.astype(int))) == 2  # one band, BT on both sides
    assert band.sum() * dz == pytest.approx(0.9e-6, rel=0.05)
    assert lz - band.sum() * dz == pytest.approx(0.8e-6, rel=0.06)
    assert abs(rep.additive_volume_fraction - fa) < 0.01
    # Ni sits in the middle of the cell, BT layer particles at the ends (BT | Ni | BT)
    z = p.positions_m[:, 2] / p.cell_m[2, 2]
    ni = p.materials == 0
    bt_layer = rep.layer_index == 0
    assert 0.3 < np.median(z[ni]) < 0.7
    assert np.mean((z[bt_layer] < 0.2) | (z[bt_layer] > 0.8)) > 0.6
    assert rep.ni_z_extent_m < 0.9e-6 + 4 * 0.25e-6
    assert packing_stats(p).max_overlap_fraction < MAX_OVERLAP_FRACTION


def test_mlcc_plain():
    p, rep = _mlcc(False)
    _check_mlcc(p, rep, 0.0)
    assert rep.n_additive == 0


@pytest.mark.slow
def test_mlcc_additive():
    p, rep = _mlcc(True)
    _check_mlcc(p, rep, 0.1)
    assert rep.n_additive > 0


def test_csv_roundtrip_and_errors(tmp_path, fast_packing):
    p = fast_packing
    f = tmp_path / "p.csv"
    x = p.fractional_positions() @ p.cell_m.T * 1e6
    np.savetxt(f, np.c_[x, p.radii_m * 1e6], delimiter=",", header="x,y,z,r", comments="")
    q = read_particle_csv(f, cell_um=p.cell_m * 1e6)
    assert np.allclose(q.positions_m, x * 1e-6) and np.allclose(q.radii_m, p.radii_m)
    assert read_particle_csv(f).n == p.n  # bounding-box cell
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z,r\n1,1,1,2\n10,10,10,-1\n")
    with pytest.raises(InputError) as e:
        read_particle_csv(bad, cell_um=50.0)
    assert e.value.field == "row 2 r" and e.value.value == -1.0
    bad.write_text("x,y,z,r\n1,1,1,2\n60,10,10,1\n")
    with pytest.raises(InputError, match="row 2 x,y,z"):
        read_particle_csv(bad, cell_um=50.0)
    bad.write_text("x,y,z,r\n10,10,10,2\n12,10,10,2\n")  # overlap 2 / 2 = 100 %
    with pytest.raises(InputError, match=r"rows \(1, 2\) overlap"):
        read_particle_csv(bad, cell_um=50.0)
    bad.write_text("x,y,z,radius\n1,1,1,2\n")
    with pytest.raises(InputError, match="header"):
        read_particle_csv(bad, cell_um=50.0)
    bad.write_text("x,y,z,r\n1,1,abc,2\n")
    with pytest.raises(InputError, match="row 1 z"):
        read_particle_csv(bad, cell_um=50.0)


def test_bad_packing_input():
    with pytest.raises(InputError, match="limit 0.6"):
        generate_packing(DIST, n=200, relative_density=0.70, seed=0)
    mono = SizeDistribution.uniform(20.0, 20.0)
    with pytest.raises(InputError, match="0.644"):
        generate_packing(mono, n=200, relative_density=0.66, seed=0)
    with pytest.raises(InputError, match="relative_density"):
        generate_packing(DIST, n=200, relative_density=0.3, seed=0)
    with pytest.raises(InputError, match="n / cell_size_um"):
        generate_packing(DIST, relative_density=0.6, seed=0)
    with pytest.raises(InputError, match="seed"):
        generate_packing(DIST, n=200, relative_density=0.6, seed=-1)
    with pytest.raises(InputError, match="target_overlap_fraction"):
        generate_packing(DIST, n=200, relative_density=0.6, target_overlap_fraction=0.5)
    with pytest.raises(InputError, match="former_volume_fraction"):
        generate_porous_packing(DIST, DIST, 1.5, n_powder=100)
    with pytest.raises(InputError, match="bt_additive_volume_fraction"):
        generate_mlcc_layer(DIST, DIST, ni_thickness_um=50, bt_thickness_um=50, bt_additive_volume_fraction=10.0,
                            lateral_size_um=200)
    with pytest.raises(InputError, match="ni_thickness"):
        generate_mlcc_layer(DIST, DIST, bt_thickness_um=50, lateral_size_um=200)
    with pytest.raises(InputError, match="n"):
        generate_packing(DIST, n=10, relative_density=0.6)  # cell smaller than twice the largest diameter


def test_cli(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('kind = "regular"\nseed = 1\ndensity = 0.6\nn = 300\n'
                   '[powder]\nkind = "uniform"\nlow_um = 15.0\nhigh_um = 25.0\n')
    out = tmp_path / "p.h5"
    assert pack_main([str(cfg), "--out", str(out)]) == 0
    p = load_packing(out)
    assert p.n == 300 and abs(p.relative_density - 0.6) < 0.003
    # the progress bar counts the 10 compression stages and the final check (stderr); --quiet has none
    err = capsys.readouterr().err
    assert "packing N=300" in err and "11/11" in err, err[-300:]
    assert pack_main([str(cfg), "--out", str(out), "--quiet"]) == 0
    assert "packing N=" not in capsys.readouterr().err
    cfg.write_text('kind = "regular"\nseed = 1\ndensity = 0.6\nn = 300\ncolour = "red"\n'
                   '[powder]\nkind = "uniform"\nlow_um = 15.0\nhigh_um = 25.0\n')
    with pytest.raises(InputError) as e:
        pack_main([str(cfg), "--out", str(out)])
    assert e.value.field == "colour"
    cfg.write_text('kind = "regular"\ndensity = 0.6\nn = 300\n'
                   '[powder]\nkind = "uniform"\nlow_um = 15.0\nhigh_um = 25.0\nmedian_um = 3\n')
    with pytest.raises(InputError) as e:
        pack_main([str(cfg), "--out", str(out)])
    assert e.value.field == "powder.median_um"
