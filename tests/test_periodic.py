"""The neighbour-list displacement is exact for batches past XLA-CPU's miscompiled size.

jax-md's ``periodic_general`` metric under ``jit(vmap)`` goes wrong past 16 384 rows in float64 on
jaxlib 0.10.2 (jaxsinter/core/periodic.py); these batches are 40 000 rows.
"""
import jax
import jax.numpy as jnp
import numpy as np
from jax_md import space

from jaxsinter.core.periodic import fractional_displacement

CELL = np.array([[11.5, 0.3, 0.1], [0.0, 10.9, 0.2], [0.0, 0.0, 12.1]])


def _pairs(n=40000, seed=0):
    rng = np.random.default_rng(seed)
    a, b = rng.random((n, 3)), rng.random((n, 3))
    ds = a - b
    ds -= np.round(ds)
    return jnp.asarray(a), jnp.asarray(b), ds @ CELL.T


def test_batched_displacement_matches_numpy_past_16384_rows():
    a, b, ref = _pairs()
    f = jax.jit(jax.vmap(lambda x, y, box: fractional_displacement(x, y, box=box), (0, 0, None)))
    assert np.abs(np.asarray(f(a, b, jnp.asarray(CELL))) - ref).max() < 1e-12


def test_batched_metric_as_the_neighbour_list_builds_it_matches_numpy():
    # partition.neighbor_list wraps a displacement in space.metric and vmaps it over candidates
    a, b, ref = _pairs(seed=1)
    metric = space.metric(fractional_displacement)
    f = jax.jit(jax.vmap(lambda x, y, box: metric(x, y, box=box) ** 2, (0, 0, None)))
    assert np.abs(np.asarray(f(a, b, jnp.asarray(CELL))) - np.sum(ref**2, -1)).max() < 1e-9
