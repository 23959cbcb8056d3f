"""Size distributions: sampling reproduces the CDF; bad input is rejected with the field named."""
import numpy as np
import pytest
from scipy import stats

from jaxsinter.errors import InputError
from jaxsinter.core.size_distribution import SizeDistribution, jamming_density_estimate

N = 4000


def _dists():
    return {
        "lognormal": SizeDistribution.lognormal(20.0, 0.3, "diameter", truncate_um=(5.0, 63.0)),
        "uniform": SizeDistribution.uniform(40.0, 63.0, "diameter"),
        "histogram_volume": SizeDistribution.histogram([5, 10, 20, 40, 63], [10, 30, 40, 20], "volume", "diameter"),
        "cdf_number": SizeDistribution.tabulated_cdf([2, 5, 10, 15], [0, 0.3, 0.8, 1.0], "number", "radius"),
    }


@pytest.mark.parametrize("name", list(_dists()))
def test_sampler_reproduces_cdf(name):
    d = _dists()[name]
    x = d.sample(N, np.random.default_rng(1))
    p1 = stats.kstest(x, d.cdf).pvalue
    y = d.sample(N, np.random.default_rng(2))
    p2 = stats.ks_2samp(x, y).pvalue
    assert p1 > 0.01 and p2 > 0.01, (p1, p2)
    lo, hi = d._support()
    assert x.min() >= lo and x.max() <= hi


def test_known_values():
    d = SizeDistribution.lognormal(20.0, 0.3, "diameter")
    assert d.cdf(20.0) == pytest.approx(0.5)
    assert d.cdf(20.0 * np.exp(0.3)) == pytest.approx(stats.norm.cdf(1.0))
    u = SizeDistribution.uniform(40.0, 60.0)
    assert u.cdf(45.0) == pytest.approx(0.25)
    # by-volume histogram: equal volume in two bins of equal width -> more small ones by number
    h = SizeDistribution.histogram([10, 20, 30], [1, 1], "volume")
    ratio = (30**4 - 20**4) / (20**4 - 10**4)  # number ratio of bin 1 to bin 2
    assert h.cdf(20.0) == pytest.approx(ratio / (1 + ratio))
    # radius vs diameter
    assert np.allclose(u.sample_radii_m(10, np.random.default_rng(0)),
                       u.sample(10, np.random.default_rng(0)) * 0.5e-6)
    # truncation renormalises
    t = SizeDistribution.lognormal(20.0, 0.3, truncate_um=(20.0, 100.0))
    assert t.cdf(20.0) == 0.0 and t.cdf(100.0) == 1.0


def test_same_rng_same_sample():
    d = _dists()["lognormal"]
    assert np.array_equal(d.sample(100, np.random.default_rng(5)), d.sample(100, np.random.default_rng(5)))


def test_jamming_estimate():
    assert jamming_density_estimate(np.ones(10)) == pytest.approx(0.634)
    r = SizeDistribution.lognormal(20.0, 0.3).radius_quantiles_um()
    assert 0.65 < jamming_density_estimate(r) < 0.67


@pytest.mark.parametrize("make, field", [
    (lambda: SizeDistribution.histogram([1, 2, 3], [0, 0]), "weights"),
    (lambda: SizeDistribution.histogram([1, 2, 3], [1, -1]), "weights[1]"),
    (lambda: SizeDistribution.histogram([-1, 2, 3], [1, 1]), "edges_um[0]"),
    (lambda: SizeDistribution.histogram([1, 3, 2], [1, 1]), "edges_um[2]"),
    (lambda: SizeDistribution.histogram([1], []), "edges_um"),
    (lambda: SizeDistribution.histogram([1, 2, 3], [1, 1], basis="mass"), "basis"),
    (lambda: SizeDistribution.lognormal(-1.0, 0.3), "median_um"),
    (lambda: SizeDistribution.lognormal(10.0, -0.3), "sigma"),
    (lambda: SizeDistribution.lognormal(10.0, 0.3, truncate_um=(20, 10)), "truncate_um"),
    (lambda: SizeDistribution.lognormal(10.0, 0.3, truncate_um=(-1, 10)), "truncate_um[0]"),
    (lambda: SizeDistribution.uniform(-2.0, 3.0), "low_um"),
    (lambda: SizeDistribution.uniform(5.0, 3.0), "high_um"),
    (lambda: SizeDistribution.uniform(5.0, 6.0, quantity="volume"), "quantity"),
    (lambda: SizeDistribution.tabulated_cdf([1, 2, 3], [0, 50, 100]), "cdf[1]"),
    (lambda: SizeDistribution.tabulated_cdf([1, 2, 3], [0, 0.7, 0.5]), "cdf[2]"),
    (lambda: SizeDistribution.tabulated_cdf([1, 2, 3], [0.1, 0.5, 1.0]), "cdf[0]"),
    (lambda: SizeDistribution.histogram([1, 2, 3], [1, 1], truncate_um=(5, 6)), "truncate_um"),
])
def test_bad_input(make, field):
    with pytest.raises(InputError) as e:
        make()
    assert e.value.field == field


def test_bad_sample_args():
    d = SizeDistribution.uniform(1.0, 2.0)
    with pytest.raises(InputError, match="n"):
        d.sample(0, np.random.default_rng(0))
    with pytest.raises(InputError, match="rng"):
        d.sample(5, 3)


def test_one_description_schema_for_packing_toml_and_sample_json():
    """The packing TOML ([powder]) and the sample JSON (size_distribution) are read by one loader
    with one key set; the packing TOML's former key ``type`` and kind ``cdf`` are errors naming
    their replacement."""
    from fitting.production import dist_from_dict
    from jaxsinter.cli.pack import distribution_from_table
    from jaxsinter.core.size_distribution import distribution_from_description

    d = {"kind": "tabulated_cdf", "sizes_um": [10.0, 20.0, 30.0], "cdf": [0.0, 0.4, 1.0], "quantity": "radius"}
    ref = SizeDistribution.tabulated_cdf([10.0, 20.0, 30.0], [0.0, 0.4, 1.0], "volume", "radius")
    x = np.linspace(10.0, 30.0, 9)
    for read in (lambda t: distribution_from_table(t, "powder"), dist_from_dict, distribution_from_description):
        np.testing.assert_allclose(read(dict(d)).cdf(x), ref.cdf(x), rtol=0, atol=1e-15)
    for bad, field, words in (({**d, "kind": "cdf"}, "powder.kind", "tabulated_cdf"),
                              ({"type": "lognormal", "median_um": 20.0, "sigma": 0.3}, "powder.type", "kind = 'lognormal'"),
                              ({"kind": "lognormal", "median_um": 20.0}, "powder.sigma", "missing"),
                              ({"kind": "lognormal", "median_um": 20.0, "sigma": 0.3, "edges_um": [1]}, "powder.edges_um",
                               "unknown key")):
        with pytest.raises(InputError, match=words) as e:
            distribution_from_table(bad, "powder")
        assert e.value.field == field


def test_schedule_temperature_is_the_engine_rule():
    """Schedule.temperature (host) and schedule_segment (engine) are one rule: linear between
    breakpoints, the last value beyond them; checked against numpy's interpolation."""
    from jaxsinter.core.schedule import from_segments, schedule_segment

    s = from_segments(700.0, [{"ramp_K_per_min": 10.0, "to_K": 1300.0}, {"hold_s": 600.0},
                              {"ramp_K_per_min": 5.0, "to_K": 1100.0}])
    t = np.concatenate([np.linspace(0.0, s.duration_s * 1.2, 501), s.times_s])
    np.testing.assert_allclose(np.asarray(s.temperature(t)), np.interp(t, s.times_s, s.temperatures_K), rtol=1e-14)
    T, slope, _ = schedule_segment(np.float64(100.0), np.asarray(s.times_s), np.asarray(s.temperatures_K))
    assert float(T) == pytest.approx(700.0 + 100.0 / 6.0) and float(slope) == pytest.approx(10.0 / 60.0)


def test_kelvin_series_rule():
    from jaxsinter.core.schedule import check_kelvin_series

    T = np.array([293.0, 600.0, 1300.0])
    np.testing.assert_array_equal(check_kelvin_series("T", T), T)
    for bad, field in ((T - 273.15, "T[row 1]"), (np.array([293.0, 350.0]), "T"), (np.array([300.0, -1.0]), "T[row 2]")):
        with pytest.raises(InputError, match="Celsius") as e:
            check_kelvin_series("T", bad)
        assert e.value.field == field
    check_kelvin_series("T", np.array([293.0, 350.0]), sintering=False)
