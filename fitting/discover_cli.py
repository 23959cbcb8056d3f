"""``fitting discover CONFIG.toml --out REPORT.json [--plot REPORT.png]``.

CONFIG.toml is a ``fitting calibrate`` configuration (same schema) with an optional
``[discover]`` table: ``candidates`` (effect names, default all of :data:`fitting.effects.EFFECTS`),
``margin_bic``, ``margin_held_out``, ``max_autocorr_z`` (see :class:`fitting.discover.Margins`).
The fitter's master curves come from :mod:`fitting.production` (simulated for the config's
``[simulation]`` settings, or served by its keyed cache). The stated noise is the sample's
``density_uncertainty`` (and ``strain_uncertainty`` for the strain columns).
"""
from __future__ import annotations

import json
import pathlib

from jaxsinter.errors import InputError

from . import calibrate as cal
from . import effects as fx
from . import model as mdl
from .discover import Margins, discover


def fitter_masters(cfg, sample_meta: dict, log=print) -> list:
    """The fitter's master curves for a config: one per ``[simulation].seeds``, simulated with the
    config's engine settings or served by the keyed cache of :mod:`fitting.production`."""
    if not isinstance(cfg, dict):
        cfg = cal.load_config(cfg)
    return mdl.simulate_master_curves(sample_meta, cal.config_seeds(cfg), cal.engine_settings(cfg), log=log)


def run_discover(cfg, log=print):
    """Read the config and data, get the fitter's master curves, run the workflow.

    Returns (report, runs, masters)."""
    from .measured import read_sample

    if not isinstance(cfg, dict):
        cfg = cal.load_config(cfg)
    sample = read_sample(cfg["data"]["sample"], cfg["data"].get("runs"))
    sigma = sample.meta.get("density_uncertainty")
    if not isinstance(sigma, (int, float)) or not sigma > 0:
        raise InputError(f"{pathlib.Path(sample.path).name}: density_uncertainty", sigma,
                         "discover compares residuals with the stated noise: give density_uncertainty > 0")
    d = dict(cfg.get("discover", {}))
    if "T_ref_K" not in cfg.get("model", {}):  # as `fitting calibrate` chooses it: the same master curves
        from .measured import reference_temperature

        choice = reference_temperature(sample.runs)
        cfg = dict(cfg, model=dict(cfg.get("model", {}), T_ref_K=choice["T_ref_K"]))
        if log:
            log(f"T_ref = {choice['T_ref_K']:g} K: {choice['why']}")
    st = cal.engine_settings(cfg)
    cands = d.pop("candidates", None)
    if cands is not None:
        fx.by_name(cands)  # an unknown effect name fails before any simulation
    try:
        margins = Margins(**d)
    except TypeError as e:
        raise InputError("[discover]", sorted(d), str(e)) from None
    masters = fitter_masters(cfg, sample.meta, log=log)
    report = discover(sample.runs, masters, st.T_ref_K, float(sigma), cal.initial_values(cfg),
                      sigma_strain=sample.meta.get("strain_uncertainty"), candidates=cands, margins=margins, log=log)
    report["sample"] = sample.path
    return report, list(sample.runs), masters


def cmd_discover(config, out, plot=None):
    report, runs, masters = run_discover(config)
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2, default=float))
    if plot:
        from .discover_plots import plot_discovery

        plot_discovery(report, runs, masters).savefig(plot, dpi=110)
    print(f"verdict: {report['verdict']}" + (f" ({', '.join(report['named'])})" if report["named"] else ""))
    print(f"wrote {out}" + (f" and {plot}" if plot else ""))
    return report


def add_parser(sub):
    p = sub.add_parser("discover", help="find the effect the base model misses (verdict, named effect, gap)")
    p.add_argument("config", help="a `fitting calibrate` CONFIG.toml (optional [discover] table)")
    p.add_argument("--out", required=True, help="REPORT.json")
    p.add_argument("--plot", default=None, help="REPORT.png")
    return p
