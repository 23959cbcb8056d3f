"""Periodic displacement in fractional coordinates for a general (triangular) cell.

jax-md's ``space.periodic_general`` computes the real-space displacement as ``box @ ds``. Under
``jit(vmap(...))`` on the CPU, jaxlib 0.10.2 miscompiles that batched 3x3 matrix-vector product once
the batch exceeds 16 384 rows in float64 (32 768 in float32): every row past that index is wrong
(``tests/test_periodic.py`` reproduces it). Neighbour lists evaluate exactly such batches (N^2
candidates in the dense search, N x 27 x cell capacity with cell lists), so wrong distances would
silently drop or invent contacts at a few hundred particles and more. The product written as an
elementwise multiply and a sum over the last axis is the same arithmetic and compiles correctly.
"""
from __future__ import annotations

import jax.numpy as jnp
from jax_md import space


def fractional_displacement(Ra, Rb, box=None, **unused_kwargs):
    """Minimum-image displacement (m) between fractional positions Ra, Rb (in [0, 1)) in the cell
    ``box`` (3x3, columns the cell vectors, m): ``box @ wrap(Ra - Rb)``.

    Signature of a jax-md displacement function (``box`` passed as a keyword), so it can be handed
    to ``partition.neighbor_list(..., fractional_coordinates=True)``; without ``box`` (jax-md
    probes the signature that way) the cell is the unit cube.
    """
    ds = space.periodic_displacement(jnp.asarray(1.0, Ra.dtype), Ra - Rb)
    if box is None:
        return ds
    return jnp.sum(box * ds[..., None, :], axis=-1)
