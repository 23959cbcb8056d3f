"""Small-N packings of broad powders (issue 16 item 3) and the exactness of the packer's pair lists.

The four powders of the issue (lognormal by number, median diameter 30 µm, sigma 0.35) at
N = 200 and 0.62 used to end with overlaps of 2.2-3.3 smaller radii: jax-md's neighbour list
computed wrong distances (an XLA CPU miscompile of the vmapped 3x3 box transform past 16 384
pairs, see jaxsinter.packing.compaction) and the packer never saw the overlapping pairs.
"""
import jax
import numpy as np
import pytest

from jaxsinter.packing.compaction import CAPTURE_GAP_FRACTION, SKIN, _prune, pair_list
from jaxsinter.errors import InputError
from jaxsinter.packing.generate import MAX_OVERLAP_FRACTION, generate_packing, packing_stats
from jaxsinter.core.size_distribution import SizeDistribution

POWDERS = [(20.0, 45.0), (15.0, 60.0), (10.0, 90.0), (27.0, 33.0)]


def _fits(radii, density):
    """Independent of the packer: the largest pair range (2 R_max + skin) is below half the cell."""
    unit = radii.mean()
    edge = (np.sum(4 / 3 * np.pi * radii**3) / density) ** (1 / 3)
    return 2.0 * radii.max() * (1 + CAPTURE_GAP_FRACTION / 2) + SKIN * unit < 0.5 * edge


@pytest.mark.parametrize("truncate", POWDERS, ids=[f"{a:g}-{b:g}um" for a, b in POWDERS])
def test_broad_powders_pack_at_n200(truncate):
    dist = SizeDistribution.lognormal(30.0, 0.35, "diameter", truncate_um=truncate)
    for seed in (1, 2, 3):
        radii = dist.sample_radii_m(200, np.random.default_rng(seed))  # the packer's own draw
        if not _fits(radii, 0.62):
            with pytest.raises(InputError, match="cell too small for the largest particle"):
                generate_packing(dist, n=200, relative_density=0.62, seed=seed)
            continue
        p = generate_packing(dist, n=200, relative_density=0.62, seed=seed)
        st = packing_stats(p)  # KD-tree over all pairs, independent of the packer's lists
        assert np.array_equal(p.radii_m, radii)
        assert abs(p.relative_density - 0.62) < 0.003
        assert st.max_overlap_fraction < 0.1 < MAX_OVERLAP_FRACTION  # docs: typically 2-4 %
        assert 0.003 < st.mean_overlap_fraction < 0.012  # target 0.005; near jamming contacts carry load
        assert 4.5 <= st.coordination <= 7.0


def test_too_small_cell_is_refused_before_work():
    dist = SizeDistribution.lognormal(30.0, 0.35, "diameter", truncate_um=(10.0, 90.0))
    with pytest.raises(InputError, match="cell too small for the largest particle at this N") as e:
        generate_packing(dist, n=30, relative_density=0.62, seed=1)
    assert e.value.field == "n" and e.value.value == 30


def _brute_pairs(s, r, lengths, skin):
    """Every pair i < j with d_ij < R_i + R_j + g_ij + skin, minimum image, by brute force."""
    out = set()
    for a in range(0, len(r), 256):
        ds = s[None, :, :] - s[a:a + 256, None, :]
        ds -= np.round(ds)
        d = np.linalg.norm(ds * lengths, axis=-1)
        ra, rb = r[a:a + 256, None], r[None, :]
        hit = d < ra + rb + CAPTURE_GAP_FRACTION * np.minimum(ra, rb) + skin
        i, j = np.nonzero(hit)
        i = i + a
        out.update((int(x), int(y)) for x, y in zip(i, j) if x < y)
    return out


def test_pair_lists_are_exact():
    """Host list (KD-tree per size class) and the on-device pruned list against brute force,
    radii over a factor 9, an orthorhombic cell, > 16 384 candidate pairs on the device."""
    rng = np.random.default_rng(5)
    n = 2000
    r = np.exp(rng.uniform(np.log(0.35), np.log(3.15), n))
    lengths = np.array([20.0, 22.0, 24.0])
    s = rng.random((n, 3))
    coarse = pair_list(s, r, lengths, skin=1.0)
    assert set(zip(*coarse.tolist())) == _brute_pairs(s, r, lengths, 1.0)
    assert coarse.shape[1] > 16384
    cap = coarse.shape[1]
    padded = np.full((2, cap + 64), n, np.int32)
    padded[:, :cap] = coarse
    s2 = np.mod(s + 0.05 * rng.standard_normal((n, 3)) / lengths, 1.0)  # moves well inside 1.0 - SKIN
    fine, count = jax.jit(_prune, static_argnums=4)(padded, s2, lengths, r, cap)  # compiled, as in the packer
    fine = np.asarray(fine)
    got = set(zip(*fine[:, fine[0] < n].tolist()))
    assert int(count) == len(got) == len(_brute_pairs(s2, r, lengths, SKIN))
    assert got == _brute_pairs(s2, r, lengths, SKIN)
