"""The engine's pair lists: the jax-md list cut to the pairs within a skin of contact
(jaxsinter.run.neighbours.near_pairs), checked against brute force over every pair."""
import dataclasses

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


def test_pair_capacity_is_a_rung_of_one_ladder():
    """Padded lengths: never below the request, at most one rung (2^(1/4), 19 %) above it past the
    smallest rung, and always a rung of 64 * 2^(k/4) rounded up to a multiple of 8 (so regrowth
    lands on the ladder too)."""
    from jaxsinter.run.neighbours import pair_capacity

    rungs = {int(np.ceil(64 * 2 ** (k / 4) / 8) * 8) for k in range(80)}
    for n in range(1, 20000, 37):
        c = pair_capacity(n)
        assert c >= n and c in rungs
        assert c <= max(64, 2 ** 0.25 * n + 8), (n, c)
    assert pair_capacity(401) == pair_capacity(427)  # two seeds of the thin MLCC film (402, 426 slots)


def test_seeds_of_one_powder_share_one_compiled_chunk():
    """Two packings of one powder and N (seeds 22 and 23: 372 and 377 pair slots, different pair
    counts) run on one compiled chunk: their padded pair lists fall on one rung (432). Seeds whose
    counts straddle a rung still compile twice (seed 21 of this powder: 359 slots, rung 368)."""
    from jaxsinter.core import params as P
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.core.schedule import isothermal
    from jaxsinter.core.size_distribution import SizeDistribution
    from jaxsinter.packing.generate import generate_packing
    from jaxsinter.run.control import CellControl, StopCondition
    from jaxsinter.run.simulate import _compiled_chunks, simulate

    dist = SizeDistribution.lognormal(35.0, 0.35, truncate_um=(15.0, 63.0))
    pr = P.params_from_materials([P.COPPER], T_ref_K=1323.0, eta=0.01)
    opts = StepOptions(chunk_steps=3)
    chunk = _compiled_chunks(opts)[0]
    before = chunk._cache_size()
    for seed in (22, 23):
        pk = generate_packing(dist, n=60, relative_density=0.62, seed=seed)
        simulate(pk, pr, isothermal(1323.0, 1e9), CellControl.free(), StopCondition(max_steps=3), opts)
    assert chunk._cache_size() == before + 1


def test_runs_that_differ_only_in_numeric_options_share_one_compiled_chunk(monkeypatch):
    """The numeric StepOptions (engine.NUMERIC_OPTIONS) reach the chunk as data: halving the step
    and tightening the tolerance compile nothing new, the numbers take effect, and the run equals
    the one whose chunk has those numbers compiled in (RunData.numerics None)."""
    from jaxsinter.core import engine
    from jaxsinter.core import params as P
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.core.schedule import isothermal
    from jaxsinter.core.size_distribution import SizeDistribution
    from jaxsinter.packing.generate import generate_packing
    from jaxsinter.run import simulate as sim
    from jaxsinter.run.control import CellControl, StopCondition

    pk = generate_packing(SizeDistribution.lognormal(35.0, 0.35, truncate_um=(15.0, 63.0)), n=60,
                          relative_density=0.62, seed=22)
    pr = P.params_from_materials([P.COPPER], T_ref_K=1323.0, eta=0.01)
    base = StepOptions(chunk_steps=20)
    finer = base._replace(max_delta_fraction=base.max_delta_fraction / 2, cg_tol=1e-9)
    run = lambda o: sim.simulate(pk, pr, isothermal(1323.0, 1e9), CellControl.free(),  # noqa: E731
                                 StopCondition(max_steps=20), o).observables
    a = run(base)
    chunk = sim._compiled_chunks(engine.compiled_options(finer))[0]
    before = chunk._cache_size()
    b = run(finer)
    assert chunk._cache_size() == before  # served by the chunk compiled for `base`
    assert b["time_s"][-1] < 0.7 * a["time_s"][-1]  # the halved step took effect
    monkeypatch.setattr(engine, "compiled_options", lambda o: o)
    monkeypatch.setattr(engine, "step_numerics", lambda o, dtype: None)
    compiled_in = run(finer)
    for k in ("time_s", "relative_density", "cg_iterations"):
        np.testing.assert_allclose(b[k], compiled_in[k], rtol=1e-12, err_msg=k)


def test_second_run_of_one_geometry_traces_nothing_and_lists_the_same_pairs():
    """jax-md jits its list-building functions inside each ``neighbor_list`` call and gives every
    allocation new cell-list functions, which key the compiled rebuild: a run used to trace and
    compile its allocation and its first rebuild afresh (0.79 s and 1.1 s on the dp3D packing).
    Runs of one geometry now share them (neighbours.list_functions, shared_cell_list): a second
    Neighbours of that geometry allocates and rebuilds without tracing anything (jax.monitoring's
    trace events: a trace precedes every compilation or persistent-cache lookup), and its lists,
    allocated and rebuilt on a moved and sheared cell, hold exactly the pairs of jax-md's own
    unshared functions."""
    import jax
    from jax_md import partition

    rng = np.random.default_rng(5)
    N = 200
    radii = np.exp(rng.normal(0.0, 0.3, N))
    L = np.cbrt(4 / 3 * np.pi * np.sum(radii**3) / 0.6)
    H = np.diag([L, L, L])
    s = jnp.asarray(rng.random((N, 3)))
    s_moved = jnp.mod(s + 0.01 * jnp.asarray(rng.standard_normal((N, 3))), 1.0)
    H_moved = jnp.asarray(H @ np.array([[0.97, 0.02, 0.0], [0.0, 0.97, 0.0], [0.0, 0.0, 0.98]]))
    rc, skin = 2 * radii.max() * (1 + 1e-6), 0.3 * radii.mean()

    def lists(nbr):
        nb = nbr.allocate(s, jnp.asarray(H), radii)
        return nb, nbr.rebuild(s_moved, H_moved, nb, radii)

    lists(Neighbours(DISPLACEMENT, H, rc, skin, 1.5, jnp.float64))
    traces = []

    def listen(event, *_args, **_kwargs):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            traces.append(event)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        shared = lists(Neighbours(DISPLACEMENT, 1.1 * H, rc, skin, 1.5, jnp.float64))  # another H0: not in the key
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert traces == []

    own = partition.neighbor_list(DISPLACEMENT, jnp.asarray(H), r_cutoff=jnp.asarray(rc), dr_threshold=jnp.asarray(skin),
                                  fractional_coordinates=True, format=partition.OrderedSparse, capacity_multiplier=1.5)
    nb = own.allocate(s, box=jnp.asarray(H))
    forced = dataclasses.replace(nb, reference_position=jnp.mod(s_moved + 0.5, 1.0))
    for mine, theirs in zip(shared, (nb, own.update(s_moved, forced, box=H_moved))):
        assert not bool(theirs.did_buffer_overflow)
        assert _keys(np.asarray(mine.idx)[:, np.asarray(mine.idx)[0] < N], N) == \
            _keys(np.asarray(theirs.idx)[:, np.asarray(theirs.idx)[0] < N], N)
