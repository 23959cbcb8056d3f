"""Particle size distributions (sizes in µm at this edge; packings convert to m).

One class, :class:`SizeDistribution`, with one constructor per kind:

* :meth:`SizeDistribution.histogram` -- bin edges + weights, by number or by volume;
* :meth:`SizeDistribution.tabulated_cdf` -- a measured cumulative curve (e.g. laser
  diffraction, usually by volume), treated as a histogram between its points;
* :meth:`SizeDistribution.lognormal` -- lognormal by number (median, sigma of ln size);
* :meth:`SizeDistribution.uniform` -- uniform by number in [low, high].

Every distribution says which size it describes: ``quantity`` is ``"radius"`` or
``"diameter"``; :meth:`sample` and :meth:`cdf` work in that quantity (µm), while
:meth:`sample_radii_m` always returns radii in metres. Each may be truncated to
``[min, max]`` (µm, same quantity); sampling is by inverse CDF with a seeded
``numpy.random.Generator``, so the same generator state gives the same sizes.
Internally every kind is a *number* CDF F(x) of the size x (volume-weighted inputs are
converted, assuming a number density uniform in x inside each bin).

A distribution is described in files (packing TOML tables, sample JSON) by one schema,
:data:`DESCRIPTION_KEYS`, read by :func:`distribution_from_description`: ``kind`` (the constructor's
name), ``quantity`` and the constructor's arguments.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import special

from ..errors import InputError, check_keys

QUANTITIES = ("radius", "diameter")
BASES = ("number", "volume")


def _check_quantity(quantity):
    if quantity not in QUANTITIES:
        raise InputError("quantity", quantity, f"must be one of {QUANTITIES}")


def _check_truncation(truncate_um):
    if truncate_um is None:
        return None
    try:
        lo, hi = (float(v) for v in truncate_um)
    except (TypeError, ValueError):
        raise InputError("truncate_um", truncate_um, "must be a pair [min, max] in µm") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise InputError("truncate_um", [lo, hi], "truncation bounds must be finite µm")
    if lo < 0:
        raise InputError("truncate_um[0]", lo, "minimum size must be >= 0 µm")
    if lo >= hi:
        raise InputError("truncate_um", [lo, hi], "min must be < max")
    return lo, hi


@dataclasses.dataclass(frozen=True)
class SizeDistribution:
    """A number distribution of particle radius or diameter (µm).

    Build it with one of the constructors; the fields are the validated internal form.

    Attributes:
      kind: "histogram" | "tabulated_cdf" | "lognormal" | "uniform".
      quantity: "radius" or "diameter": what ``sample``/``cdf`` speak about.
      edges_um: (K+1,) bin edges (µm) of the piecewise-uniform number density
        (histogram, tabulated CDF, uniform); empty for lognormal.
      number_cdf_at_edges: (K+1,) number CDF at ``edges_um`` (0 ... 1).
      median_um, sigma: lognormal parameters (ln x ~ Normal(ln median, sigma)).
      truncate_um: (min, max) in µm or None.
    """

    kind: str
    quantity: str
    edges_um: np.ndarray
    number_cdf_at_edges: np.ndarray
    median_um: float = float("nan")
    sigma: float = float("nan")
    truncate_um: tuple[float, float] | None = None

    # ---- constructors -------------------------------------------------------------
    @classmethod
    def histogram(cls, edges_um, weights, basis: str = "number", quantity: str = "diameter",
                  truncate_um=None) -> "SizeDistribution":
        """Histogram: ``edges_um`` (K+1,) increasing bin edges (µm), ``weights`` (K,) >= 0.

        ``basis`` says whether the weights are number or volume fractions (any
        normalisation; percentages are fine as long as each is <= 100 and they sum
        to 100 at most when given as percent -- only ratios matter).
        """
        _check_quantity(quantity)
        if basis not in BASES:
            raise InputError("basis", basis, f"must be one of {BASES}")
        edges = np.asarray(edges_um, dtype=np.float64).ravel()
        w = np.asarray(weights, dtype=np.float64).ravel()
        if edges.size < 2:
            raise InputError("edges_um", edges.tolist(), "need at least two bin edges (one bin)")
        if w.size != edges.size - 1:
            raise InputError("weights", w.size, f"need one weight per bin ({edges.size - 1})")
        if not np.isfinite(edges).all():
            raise InputError("edges_um", edges.tolist(), "bin edges must be finite")
        if edges[0] < 0:
            raise InputError("edges_um[0]", float(edges[0]), "sizes must be >= 0 µm")
        if (np.diff(edges) <= 0).any():
            k = int(np.argmax(np.diff(edges) <= 0))
            raise InputError(f"edges_um[{k + 1}]", float(edges[k + 1]), "bin edges must increase strictly")
        if not np.isfinite(w).all():
            raise InputError("weights", w.tolist(), "weights must be finite")
        if (w < 0).any():
            k = int(np.argmax(w < 0))
            raise InputError(f"weights[{k}]", float(w[k]), "weights must be >= 0")
        if w.sum() <= 0:
            raise InputError("weights", w.tolist(), "empty distribution: all weights are zero")
        if basis == "volume":
            a, b = edges[:-1], edges[1:]
            mean_x3 = (b**4 - a**4) / (4.0 * (b - a))  # <x^3> in a bin with uniform number density
            w = w / mean_x3
        cdf = np.concatenate([[0.0], np.cumsum(w)]) / w.sum()
        return cls("histogram", quantity, edges, cdf, truncate_um=_check_truncation(truncate_um))._checked()

    @classmethod
    def tabulated_cdf(cls, sizes_um, cdf, basis: str = "volume", quantity: str = "diameter",
                      truncate_um=None) -> "SizeDistribution":
        """Measured cumulative curve: ``sizes_um`` (K,) increasing, ``cdf`` (K,) in [0, 1].

        The first value is the fraction below ``sizes_um[0]`` and must be 0; the last must
        be 1 (give fractions, not percent). ``basis``: "volume" (laser diffraction) or
        "number". Between points the number density is taken uniform in size.
        """
        x = np.asarray(sizes_um, dtype=np.float64).ravel()
        F = np.asarray(cdf, dtype=np.float64).ravel()
        if x.size < 2:
            raise InputError("sizes_um", x.tolist(), "need at least two points of the CDF")
        if F.shape != x.shape:
            raise InputError("cdf", F.size, f"need one CDF value per size ({x.size})")
        if not np.isfinite(F).all():
            raise InputError("cdf", F.tolist(), "CDF values must be finite")
        if (F < 0).any():
            k = int(np.argmax(F < 0))
            raise InputError(f"cdf[{k}]", float(F[k]), "CDF values must be >= 0")
        if (F > 1 + 1e-9).any():
            k = int(np.argmax(F > 1 + 1e-9))
            raise InputError(f"cdf[{k}]", float(F[k]), "CDF above 1 (100 %); give fractions in [0, 1]")
        if (np.diff(F) < 0).any():
            k = int(np.argmax(np.diff(F) < 0))
            raise InputError(f"cdf[{k + 1}]", float(F[k + 1]), "CDF must be non-decreasing")
        if abs(F[0]) > 1e-9:
            raise InputError("cdf[0]", float(F[0]), "the CDF must start at 0 (nothing below the first size)")
        if abs(F[-1] - 1.0) > 1e-6:
            raise InputError(f"cdf[{F.size - 1}]", float(F[-1]), "the CDF must end at 1")
        return cls.histogram(x, np.diff(F), basis=basis, quantity=quantity, truncate_um=truncate_um)._replace_kind(
            "tabulated_cdf")

    @classmethod
    def lognormal(cls, median_um: float, sigma: float, quantity: str = "diameter",
                  truncate_um=None) -> "SizeDistribution":
        """Lognormal by number: ln x ~ Normal(ln ``median_um``, ``sigma``) (sigma dimensionless)."""
        _check_quantity(quantity)
        median_um, sigma = float(median_um), float(sigma)
        if not (np.isfinite(median_um) and median_um > 0):
            raise InputError("median_um", median_um, "median size must be > 0 µm")
        if not (np.isfinite(sigma) and sigma >= 0):
            raise InputError("sigma", sigma, "sigma of ln(size) must be >= 0")
        return cls("lognormal", quantity, np.zeros(0), np.zeros(0), median_um=median_um, sigma=sigma,
                   truncate_um=_check_truncation(truncate_um))._checked()

    @classmethod
    def uniform(cls, low_um: float, high_um: float, quantity: str = "diameter") -> "SizeDistribution":
        """Uniform by number in [``low_um``, ``high_um``] (µm); ``low_um == high_um`` is monodisperse."""
        _check_quantity(quantity)
        low_um, high_um = float(low_um), float(high_um)
        if not (np.isfinite(low_um) and low_um > 0):
            raise InputError("low_um", low_um, "sizes must be > 0 µm")
        if not (np.isfinite(high_um) and high_um >= low_um):
            raise InputError("high_um", high_um, f"must be >= low_um = {low_um}")
        if high_um == low_um:  # monodisperse: a one-bin histogram of negligible width
            high_um = low_um * (1 + 1e-12)
        return cls("uniform", quantity, np.array([low_um, high_um]), np.array([0.0, 1.0]))._checked()

    # ---- internals ----------------------------------------------------------------
    def _replace_kind(self, kind):
        return dataclasses.replace(self, kind=kind)

    def _checked(self) -> "SizeDistribution":
        lo, hi = self._support()
        if hi <= lo or self._raw_cdf(hi) - self._raw_cdf(lo) <= 0:
            raise InputError("truncate_um", self.truncate_um,
                             "empty distribution: no probability inside the truncation window")
        if self._ppf(np.array([0.0]))[0] <= 0 and self._raw_cdf(0.0) > 0:
            raise InputError("distribution", self.kind, "puts probability on non-positive sizes")
        return self

    def _support(self):
        if self.kind == "lognormal":
            lo, hi = 0.0, np.inf
        else:
            lo, hi = float(self.edges_um[0]), float(self.edges_um[-1])
        if self.truncate_um is not None:
            lo, hi = max(lo, self.truncate_um[0]), min(hi, self.truncate_um[1])
        return lo, hi

    def _raw_cdf(self, x):
        x = np.asarray(x, dtype=np.float64)
        if self.kind == "lognormal":
            with np.errstate(divide="ignore"):
                z = (np.log(np.maximum(x, 0.0)) - np.log(self.median_um)) / max(self.sigma, 1e-300)
            if self.sigma == 0:
                return (x >= self.median_um).astype(np.float64)
            return special.ndtr(z)
        return np.interp(x, self.edges_um, self.number_cdf_at_edges, left=0.0, right=1.0)

    def _raw_ppf(self, u):
        u = np.asarray(u, dtype=np.float64)
        if self.kind == "lognormal":
            return self.median_um * np.exp(self.sigma * special.ndtri(np.clip(u, 1e-300, 1 - 1e-16)))
        F, e = self.number_cdf_at_edges, self.edges_um
        k = np.clip(np.searchsorted(F, u, side="right") - 1, 0, len(F) - 2)
        # skip empty bins (F[k+1] == F[k]): searchsorted(side="right") already lands past them
        dF = F[k + 1] - F[k]
        t = np.where(dF > 0, (u - F[k]) / np.where(dF > 0, dF, 1.0), 0.0)
        return e[k] + np.clip(t, 0.0, 1.0) * (e[k + 1] - e[k])

    def _ppf(self, q):
        lo, hi = self._support()
        Flo, Fhi = self._raw_cdf(lo), self._raw_cdf(hi)
        x = self._raw_ppf(Flo + np.asarray(q) * (Fhi - Flo))
        return np.clip(x, lo, hi)

    # ---- public API ---------------------------------------------------------------
    def cdf(self, x_um) -> np.ndarray:
        """Number CDF at size ``x_um`` (µm, in this distribution's ``quantity``), truncation applied."""
        lo, hi = self._support()
        Flo, Fhi = self._raw_cdf(lo), self._raw_cdf(hi)
        F = (self._raw_cdf(np.clip(x_um, lo, hi)) - Flo) / (Fhi - Flo)
        return np.where(np.asarray(x_um) < lo, 0.0, np.where(np.asarray(x_um) >= hi, 1.0, F))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) sizes in µm of this distribution's ``quantity``, drawn with ``rng`` (inverse CDF)."""
        n = int(n)
        if n < 1:
            raise InputError("n", n, "number of particles must be >= 1")
        if not isinstance(rng, np.random.Generator):
            raise InputError("rng", type(rng).__name__, "must be a numpy.random.Generator (seeded)")
        x = self._ppf(rng.random(n))
        if (x <= 0).any():
            raise InputError("distribution", self.kind, "sampled a size <= 0 µm; truncate it above 0")
        return x

    def to_radius_um(self, x_um) -> np.ndarray:
        """Convert sizes of this distribution's ``quantity`` (µm) to radii (µm)."""
        return np.asarray(x_um, dtype=np.float64) * (0.5 if self.quantity == "diameter" else 1.0)

    def sample_radii_m(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n,) radii in metres."""
        return self.to_radius_um(self.sample(n, rng)) * 1e-6

    def radius_quantiles_um(self, n: int = 4096) -> np.ndarray:
        """(n,) radii (µm) at the mid-quantiles (k + 1/2)/n: a deterministic stand-in sample."""
        return self.to_radius_um(self._ppf((np.arange(n) + 0.5) / n))

    def mean_radius_um(self) -> float:
        """Number-mean radius (µm), from the mid-quantiles."""
        return float(self.radius_quantiles_um().mean())

    def mean_volume_um3(self) -> float:
        """Number-mean particle volume 4/3 pi <r^3> (µm^3), from the mid-quantiles."""
        return float(4.0 / 3.0 * np.pi * np.mean(self.radius_quantiles_um() ** 3))


def radius_polydispersity(radii) -> tuple[float, float]:
    """(delta, S) of a set of radii: delta = std/mean (by number), S = skewness (by number)."""
    r = np.asarray(radii, dtype=np.float64)
    m, s = r.mean(), r.std()
    if s == 0:
        return 0.0, 0.0
    return float(s / m), float(np.mean((r - m) ** 3) / s**3)


def jamming_density_estimate(radii) -> float:
    """Random-close-packing density of spheres with these radii (dimensionless).

    Desmond & Weeks, Phys. Rev. E 90, 022204 (2014), fit to simulations of frictionless
    spheres: phi_RCP = 0.634 + 0.0658 delta + 0.0857 S delta^2, delta = std/mean of the
    radius, S its skewness. 0.634 for monodisperse; it rises with polydispersity.
    """
    d, S = radius_polydispersity(radii)
    return float(0.634 + 0.0658 * d + 0.0857 * S * d**2)


# kind -> (required keys, optional keys) of a distribution description; ``quantity`` is optional
# in every kind (default "diameter"). The keys are the constructors' argument names.
DESCRIPTION_KEYS = {
    "lognormal": (("median_um", "sigma"), ("truncate_um",)),
    "uniform": (("low_um", "high_um"), ()),
    "histogram": (("edges_um", "weights"), ("basis", "truncate_um")),
    "tabulated_cdf": (("sizes_um", "cdf"), ("basis", "truncate_um")),
}
_OLD_KINDS = {"cdf": "tabulated_cdf"}  # the packing TOML's former name of a kind


def distribution_from_description(d, where: str = "size_distribution", extra_kinds=()) -> SizeDistribution:
    """A :class:`SizeDistribution` from its description ``{"kind": ..., "quantity": ..., <arguments>}``
    (sizes in µm; kinds and keys in :data:`DESCRIPTION_KEYS`); ``where`` names it in errors. Unknown
    and missing keys are errors, and so is the former key ``type`` (now ``kind``)."""
    if not isinstance(d, dict):
        raise InputError(where, d, "must be a table with a 'kind'")
    kinds = sorted(DESCRIPTION_KEYS) + sorted(extra_kinds)
    if "type" in d:
        kind = _OLD_KINDS.get(d["type"], d["type"])
        raise InputError(f"{where}.type", d["type"], f"renamed: write kind = {kind!r} (kinds: {kinds})")
    if "kind" not in d:
        raise InputError(f"{where}.kind", None, f"missing required key (kinds: {kinds})")
    kind = d["kind"]
    if kind in _OLD_KINDS:
        raise InputError(f"{where}.kind", kind, f"renamed: write kind = {_OLD_KINDS[kind]!r}")
    if kind not in DESCRIPTION_KEYS:
        raise InputError(f"{where}.kind", kind, f"must be one of {kinds}")
    required, optional = DESCRIPTION_KEYS[kind]
    check_keys(d, {"kind", "quantity", *required, *optional}, where, f"key for kind {kind!r}")
    for k in required:
        if k not in d:
            raise InputError(f"{where}.{k}", None, f"missing required key for kind {kind!r}")
    args = {k: d[k] for k in (*required, *optional) if k in d}
    return getattr(SizeDistribution, kind)(**args, quantity=d.get("quantity", "diameter"))
