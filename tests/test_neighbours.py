"""The engine's pair lists: the jax-md list cut to the pairs within a skin of contact
(jaxsinter.run.neighbours.near_pairs), checked against brute force over every pair."""
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsinter.core import rate_problem as rp
from jaxsinter.run.neighbours import DISPLACEMENT, Neighbours


def _brute_force(s, H, radii, reach):
    """Keys i * N + j (i < j) of every pair with |l| < R_i + R_j + reach, the engine's branch vectors."""
    N = radii.size
    i, j = np.triu_indices(N, 1)
    l = np.asarray(rp.branch_vectors(jnp.asarray(s), jnp.asarray(H), jnp.asarray(i), jnp.asarray(j)))
    d = np.linalg.norm(l, axis=0)
    keep = d < radii[i] + radii[j] + reach
    return set((i[keep] * N + j[keep]).tolist())


def _keys(pairs, N):
    return set((np.minimum(pairs[0], pairs[1]).astype(np.int64) * N + np.maximum(pairs[0], pairs[1])).tolist())


@pytest.mark.parametrize("shear", [0.0, 0.15])
def test_near_pairs_are_exactly_the_pairs_within_a_skin_of_contact(shear):
    rng = np.random.default_rng(3)
    N = 300
    radii = np.exp(rng.normal(np.log(1.0), 0.4, N))  # broad sizes: most 2 r_max pairs are far apart
    L = 1.05 * np.cbrt(4 / 3 * np.pi * np.sum(radii**3) / 0.6)
    H = np.array([[L, shear * L, 0.0], [0.0, L, 0.0], [0.0, 0.0, L]])
    s = rng.random((N, 3))
    skin = 0.3 * radii.mean()
    nbr = Neighbours(DISPLACEMENT, H, 2 * radii.max() * (1 + 1e-6), skin, 1.5, jnp.float64)
    nb = nbr.allocate(jnp.asarray(s), jnp.asarray(H), None)
    near = nbr.near_pairs(nb, s, H, radii)
    listed = np.asarray(nb.idx)
    listed = listed[:, listed[0] < N]
    assert _keys(near, N) == _brute_force(s, H, radii, skin)
    assert _keys(near, N) <= _keys(listed, N)
    # the cut is worth making: far fewer than the listed pairs, and every contact among them
    assert near.shape[1] < 0.6 * listed.shape[1], (near.shape, listed.shape)
    assert _brute_force(s, H, radii, 0.0) <= _keys(near, N)
