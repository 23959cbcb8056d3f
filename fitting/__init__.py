"""Calibration of jaxsinter's diffusion parameters on dilatometry (densification) curves.

Public API (SI units; the physics behind it: docs/physics.md):

  measured data   read_sample, read_run_csv, MeasuredSample, MeasuredRun
  master curves   simulate_master_curves, EngineSettings, MasterCurve, observe
  calibration     run_calibration (config-driven, what ``fitting calibrate`` runs), result_json,
                  CalibrationResult; the array-level fit is ``fitting.calibrate.calibrate`` (the
                  name ``fitting.calibrate`` is the module)
  prediction      run_prediction (config-driven, ``fitting predict``), predict_runs, Prediction,
                  write_prediction_csv
  discrepancy     run_discover (config-driven, ``fitting discover``), EFFECTS (the effect
                  registry); the array-level workflow is ``fitting.discover.discover``

Modules: ``measured`` (readers and validation), ``model`` (the differentiable forward model: the
master curve rho(Theta) from the engine and the Theta-surrogate, exact for one Arrhenius
mechanism, plus the observation effects, off by default), ``production`` (engine runs and the
master-curve cache), ``calibrate`` (loss, Adam then Levenberg-Marquardt, multi-start, covariance,
seed spread, identifiability), ``quality`` (chi^2 against the stated noise, extrapolation),
``predict`` (transfer to another sample without refit), ``effects`` (the registry of effects
the base model leaves out), ``discover`` (the discrepancy workflow; ``discover_cli``,
``discover_plots``), ``importer`` (``fitting import``:
dilatometry exports to the project's CSV and sample JSON), ``plots``, ``cli`` (``fitting
calibrate|predict|import|demo``), ``bench``.

Names are resolved on first use, so ``import fitting`` stays cheap and the command line
imports only what a command needs. Importing any module of ``fitting`` imports ``jaxsinter``,
which switches JAX to float64 first.
"""
from jaxsinter.lazy_exports import lazy_exports

_WHERE = {
    "MeasuredRun": "measured", "MeasuredSample": "measured", "read_run_csv": "measured",
    "read_sample": "measured",
    "EngineSettings": "production", "simulate_master_curves": "production",
    "MasterCurve": "model", "observe": "model",
    "CalibrationResult": "calibrate", "result_json": "calibrate",
    "run_calibration": "calibrate",
    "Prediction": "predict", "predict_runs": "predict", "run_prediction": "predict",
    "write_prediction_csv": "predict",
    "run_discover": "discover_cli", "EFFECTS": "effects",
}

__all__, __getattr__, __dir__ = lazy_exports(__name__, _WHERE, globals())
