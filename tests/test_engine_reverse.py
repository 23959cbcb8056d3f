"""Reverse mode through the engine: jax.grad over checkpointed chunks against forward mode and
finite differences (default options: rotations and neck moments on), with each integrator (Heun's
second solve is transposed too)."""
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax_md import partition

from jaxsinter.core import engine
from jaxsinter.core import params as P
from jaxsinter.core import rate_problem as rp
from jaxsinter.io.packing_file import load_packing
from jaxsinter.run.neighbours import DISPLACEMENT

T_REF, T_RUN = 1773.0, 1750.0
ALUMINA = Path(__file__).parent / "data" / "alumina_lognormal_n120.h5"
STEPS, CHUNKS = 6, 2
T_END = 5.5e-5  # s: inside the second chunk (the 9th step starts at 5.1e-5 s, the 10th at 6.3e-5 s)


@pytest.fixture(scope="module", params=["euler", "heun"])
def case(request):
    pk = load_packing(ALUMINA)
    H0 = jnp.asarray(pk.cell_m)
    r_c, skin = 2 * float(pk.radii_m.max()) * (1 + 1e-6), 0.6 * float(pk.radii_m.mean())
    nf = partition.neighbor_list(DISPLACEMENT, H0, r_cutoff=jnp.asarray(r_c), dr_threshold=jnp.asarray(skin),
                                 fractional_coordinates=True, format=partition.OrderedSparse, capacity_multiplier=1.5)
    s0 = jnp.asarray(pk.fractional_positions())
    idx = nf.allocate(s0, box=H0).idx  # generous skin: one list for the whole (short) run
    state = engine.State(s0, H0, jnp.asarray(0.0), jnp.asarray(0.0))
    aux = engine.initial_aux(state, idx.shape[1], jnp.float64, True)
    # a time stop inside the second chunk: the final density then depends on Delta_b and Q_b
    # (after a fixed number of geometric steps only the time would)
    data = engine.RunData(radii=jnp.asarray(pk.radii_m), materials=jnp.asarray(pk.materials),
                          sched_t=jnp.asarray([0.0, 1e9]), sched_T=jnp.asarray([T_RUN, T_RUN]),
                          t_end=jnp.asarray(T_END), rho_stop=jnp.asarray(2.0), free_mask=jnp.ones(6),
                          sigma_ext=jnp.zeros(6), strain_rate=jnp.zeros((2, 6)), strain_rate_t=jnp.asarray([0.0, 1e9]),
                          H0=H0, r_contact=jnp.asarray(r_c), skin=jnp.asarray(skin),
                          opened_outside=jnp.asarray(0, jnp.int32))
    pr = P.params_from_materials([P.ALUMINA], T_ref_K=T_REF, eta=0.01)
    pairs = rp.PairList(idx)
    opts = engine.StepOptions(chunk_steps=STEPS, cg_tol=1e-12, integrator=request.param)
    chunk = jax.checkpoint(engine.make_chunk(opts))

    def density(p):
        def body(carry, _):
            st, ax = carry
            st, ax, rec = chunk(st, ax, p, data, pairs)
            return (st, ax), rec["valid"].sum()

        (st, ax), n = jax.lax.scan(body, (state, aux), None, length=CHUNKS)
        return engine.relative_density(st.H, data.radii), (n.sum(), ax.frozen)

    return pr, density


@pytest.mark.slow
def test_grad_equals_forward_mode_and_finite_differences(case):
    pr, density = case
    (rho, (n_steps, frozen)), grad = jax.jit(jax.value_and_grad(density, has_aux=True))(pr)
    assert STEPS < int(n_steps) < STEPS * CHUNKS and not bool(frozen)  # stopped by time, list never exhausted
    assert rho > 0.587
    leaves = ("log_delta_ref", "Q_b", "eta", "gamma_s", "psi")
    zero = jax.tree_util.tree_map(jnp.zeros_like, pr)
    dirs = [zero._replace(pair=zero.pair._replace(**{leaf: jnp.ones((1, 1))})) for leaf in leaves]
    stack = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *dirs)
    jvps = jax.jit(jax.vmap(lambda d: jax.jvp(lambda q: density(q)[0], (pr,), (d,))[1]))(stack)
    for leaf, jvp in zip(leaves, np.asarray(jvps)):
        g = float(getattr(grad.pair, leaf)[0, 0])
        assert g != 0.0, leaf
        # the same linearisation transposed: round-off apart (measured 1e-15 relative)
        assert abs(g - jvp) <= 1e-9 * abs(jvp), (leaf, g, jvp)
    dens = jax.jit(lambda p: density(p)[0])
    # central differences with steps small enough not to straddle a change of the limiting pair
    for leaf, h in (("log_delta_ref", 1e-5), ("eta", 1e-7)):
        shift = lambda sign: pr._replace(pair=pr.pair._replace(**{leaf: getattr(pr.pair, leaf) + sign * h}))  # noqa: E731
        fd = (float(dens(shift(1))) - float(dens(shift(-1)))) / (2 * h)
        g = float(getattr(grad.pair, leaf)[0, 0])
        assert abs(g / fd - 1) < 1e-4, (leaf, g, fd)
