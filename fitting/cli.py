"""Command line: ``fitting calibrate|predict|import|demo``.

  fitting calibrate CONFIG.toml --out RESULT.json [--png FIG.png]
  fitting predict CONFIG.toml --params RESULT.json --out PRED.csv [--png FIG.png]
  fitting import EXPORT.csv... --heating-rate R... --temperature-unit C|K --name NAME --out DIR
  fitting demo [--out DIR]     calibrate on data_synthetic/, predict the porous sample, figure
  fitting bench calibration|discover [--json FILE]   benchmarks (fitting/bench.py)
"""
from __future__ import annotations

import json
import math
import pathlib
import sys
import time

import jax

from jaxsinter.errors import ArgumentParser, InputError

# The bundled synthetic data: inside the package when installed from a wheel (setup.py copies the
# repository's top-level data_synthetic/ there), else that top-level folder (checkout, editable install).
_HERE = pathlib.Path(__file__).resolve().parent
DATA = _HERE / "data_synthetic" if (_HERE / "data_synthetic").is_dir() else _HERE.parent / "data_synthetic"


def _dump(obj, path):
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, default=float))


def cmd_calibrate(cfg, out, png=None):
    from . import plots
    from .calibrate import result_json, run_calibration

    res = run_calibration(cfg)
    d = result_json(res)
    _dump(d, out)
    png = png or str(pathlib.Path(out).with_suffix(".png"))
    plots.plot_calibration(res).savefig(png, dpi=120)
    p = d["parameters"]
    print(f"Delta_ref = {p['delta_ref']['value']:.4g} m^6/J/s (rel. SE {p['delta_ref']['relative_se_total']:.3f}), "
          + (f"Q_b = {p['Q_b_kJ_per_mol']['value']:.2f} +- {p['Q_b_kJ_per_mol']['se_total']:.2f} kJ/mol" if "Q_b_kJ_per_mol" in p else ""))
    lof = d["lack_of_fit"]
    rms = ", ".join(f"{k} {v:.4f}" for k, v in d["rms_residual_density_per_run"].items())
    chi = "not available (no density_uncertainty stated)" if lof["chi2_reduced"] is None else f"{lof['chi2_reduced']:.3g}"
    print(f"RMS density residual per run: {rms}; reduced chi^2 {chi} ({lof['dof']} dof)")
    for w in d["warnings"]:
        print("WARNING: " + w)
    if lof.get("poor_fit"):
        print("NOTE: " + d["standard_errors_note"])
    print(f"wrote {out} and {png}")
    return res, d


def cmd_predict(cfg, params, out, png=None, override=None):
    from . import plots
    from .predict import run_prediction, write_prediction_csv

    pred = run_prediction(cfg, params, override=override)
    write_prediction_csv(pred, out)
    _dump(pred.summary(), pathlib.Path(out).with_suffix(".json"))
    png = png or str(pathlib.Path(out).with_suffix(".png"))
    plots.plot_prediction(pred).savefig(png, dpi=120)
    print(f"RMS density error: {pred.rms}")
    for w in pred.summary()["warnings"]:
        print("WARNING: " + w)
    print(f"wrote {out}, {pathlib.Path(out).with_suffix('.json')} and {png}")
    return pred


def cmd_demo(out_dir):
    from . import plots
    from .calibrate import result_json, run_calibration
    from .predict import run_prediction, write_prediction_csv

    t0 = time.time()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = run_calibration(str(DATA / "calibrate.toml"))
    d = result_json(res)
    _dump(d, out / "calibration.json")
    pred = run_prediction(str(DATA / "predict.toml"), d)
    write_prediction_csv(pred, out / "prediction_porous.csv")
    alt = run_prediction(str(DATA / "predict.toml"), d,
                         override={"log_delta_ref": d["parameters"]["log_delta_ref"]["value"] + math.log(2.0)})
    summ = dict(pred.summary(), rms_with_delta_ref_doubled=alt.rms, wall_s=time.time() - t0)
    _dump(summ, out / "prediction_porous.json")
    plots.plot_demo(res, pred, out / "demo.png", pred_alt=alt)
    p = d["parameters"]
    print(f"calibrated on {d['runs']}: Delta_ref = {p['delta_ref']['value']:.4g} m^6/J/s "
          f"(rel. SE {p['delta_ref']['relative_se_total']:.3f}), Q_b = {p['Q_b_kJ_per_mol']['value']:.2f} "
          f"+- {p['Q_b_kJ_per_mol']['se_total']:.2f} kJ/mol, corr {d['correlation']}")
    print(f"porous prediction RMS {pred.rms['all']:.4f} (Delta_ref x2: {alt.rms['all']:.4f}); "
          f"{time.time() - t0:.0f} s; wrote {out}/")
    return d, summ


def main(argv=None):
    from jaxsinter.run.compilation_cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()
    ap = ArgumentParser(prog="fitting", description="Calibrate jaxsinter on densification curves.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("calibrate", help="fit ln Delta_ref, Q_b (...) on a sample's runs")
    c.add_argument("config")
    c.add_argument("--out", required=True, help="RESULT.json")
    c.add_argument("--png", default=None)
    p = sub.add_parser("predict", help="predict a sample with calibrated parameters (no refit)")
    p.add_argument("config")
    p.add_argument("--params", required=True, help="RESULT.json of `fitting calibrate`")
    p.add_argument("--out", required=True, help="PRED.csv")
    p.add_argument("--png", default=None)
    d = sub.add_parser("demo", help="calibrate on data_synthetic, predict the porous sample, write the figure")
    d.add_argument("--out", default="fitting_demo")
    from .importer import add_parser as add_import_parser, run_cli as run_import

    add_import_parser(sub)
    from .discover_cli import add_parser as add_discover_parser, cmd_discover

    add_discover_parser(sub)
    from . import bench

    bench.add_arguments(sub.add_parser("bench", help="benchmarks: calibration, discover (wall time split)"))
    a = ap.parse_args(argv)
    try:
        if a.cmd == "calibrate":
            cmd_calibrate(a.config, a.out, a.png)
        elif a.cmd == "predict":
            cmd_predict(a.config, a.params, a.out, a.png)
        elif a.cmd == "import":
            run_import(a)
        elif a.cmd == "discover":
            cmd_discover(a.config, a.out, a.plot)
        elif a.cmd == "demo":
            cmd_demo(a.out)
        elif a.cmd == "bench":
            bench.main(a)
    except (InputError, OSError) as e:  # OSError: a file that cannot be read or written
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
