"""The 20 µm heating-rate study as committed (notebooks/mlcc_results/L20_r50_r5.h5: `jaxsinter
sweep` of L20.toml, 20 µm x 20 µm films of 3 880 particles, seeds 0-2, 50 and 5 K/min), read back
and recomputed, not rerun (its six ramps took about 12 CPU-hours).

What is checked: the file is complete and its variants are the study's (three seeds, two rates,
each seed's film the same at both rates); each variant's stored discontinuity and holes are what
the discontinuity measure gives on its stored final film at the sweep's pixel (so the README's
table cannot drift from the file, nor the measure from the one the sweep used); and the
heating-rate claim: 5 K/min opens at least RATE_FACTOR times the 50 K/min discontinuity on every
seed. RATE_FACTOR = 3 was fixed with seeds 0 and 1 known (5.1x, 6.1x) and seed 2 still running,
from the 5 µm films' smallest ratio (3.2x on seed 0); the 4 µm films of tests/test_mlcc_trends.py
assert 2x."""
import dataclasses
import json
import pathlib

import h5py
import numpy as np
import pytest

from jaxsinter.mlcc.discontinuity import discontinuity
from jaxsinter.mlcc.sweep_file import packing_digest, stored_packings

STUDY = pathlib.Path(__file__).resolve().parent.parent / "notebooks" / "mlcc_results" / "L20_r50_r5.h5"
RATE_FACTOR = 3.0


@pytest.fixture(scope="module")
def study():
    with h5py.File(STUDY, "r") as f:
        n = int(f.attrs["n_variants"])
        rates, seeds = f["variants/heating_rate"][()], f["variants/seed"][()]
        runs = [f[f"runs/{b}"] for b in range(n)]
        rows = [dict(done=bool(g.attrs["done"]), discontinuity=float(g.attrs["discontinuity"]),
                     n_holes=int(g.attrs["n_holes"]), hole_areas_m2=g["hole_areas_m2"][()],
                     final_positions_m=g["final/positions_m"][()], final_cell_m=g["final/cell_m"][()])
                for g in runs]
        complete = bool(f.attrs["complete"])
        pixel_fraction = json.loads(f.attrs["config"])["numerics"]["pixel_fraction"]  # the sweep's raster
    return complete, rates, seeds, rows, stored_packings(STUDY, n), pixel_fraction


def test_study_file_is_complete_and_holds_three_seeds_at_two_rates(study):
    complete, rates, seeds, rows, films, _ = study
    assert complete and all(r["done"] for r in rows)
    assert sorted(zip(seeds.tolist(), rates.tolist())) == [(s, r) for s in (0, 1, 2) for r in (5.0, 50.0)]
    by_seed = {}
    for s, film in zip(seeds, films):
        by_seed.setdefault(int(s), set()).add(packing_digest(film))
    assert all(len(d) == 1 for d in by_seed.values()), by_seed  # one film per seed at both rates
    assert len({d for ds in by_seed.values() for d in ds}) == 3  # three different films
    assert {film.n for film in films} == {3880}


def test_stored_discontinuity_is_the_measure_of_the_stored_final_film(study):
    _, _, _, rows, films, pixel_fraction = study
    for b, (row, film) in enumerate(zip(rows, films)):
        final = dataclasses.replace(film, positions_m=row["final_positions_m"], cell_m=row["final_cell_m"])
        pixel = pixel_fraction * float(film.radii_m[film.materials == 0].min())
        d = discontinuity(final, "Ni", pixel_size_m=pixel)
        assert d.discontinuity == pytest.approx(row["discontinuity"], abs=1e-12), b
        assert d.n_holes == row["n_holes"], b
        np.testing.assert_allclose(np.sort(d.hole_areas_m2), np.sort(row["hole_areas_m2"]), rtol=1e-12)


def test_slow_heating_opens_at_least_three_times_the_fast_discontinuity_on_every_seed(study):
    _, rates, seeds, rows, _, _ = study
    d = {(int(s), float(r)): row["discontinuity"] for s, r, row in zip(seeds, rates, rows)}
    ratios = {s: d[(s, 5.0)] / d[(s, 50.0)] for s in (0, 1, 2)}
    assert all(v >= RATE_FACTOR for v in ratios.values()), ratios
