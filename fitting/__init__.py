"""Calibration of jaxsinter's diffusion parameters on dilatometry (densification) curves.

Modules:
  measured   readers of measured runs (CSV) and sample descriptions (JSON), with validation;
  model      the differentiable forward model: master curve rho(Theta) from the engine +
             Theta-surrogate (exact for one Arrhenius mechanism) + observation model
             (thermal expansion alpha, temperature lag tau; off by default);
  calibrate  loss, optimisers (optax Adam, Levenberg-Marquardt with forward-mode Jacobian),
             multi-start, covariance, seed spread, identifiability; the engine-tangent
             Gauss-Newton path for parameters that break the Theta collapse;
  predict    transfer to another sample without refit (RMS error, uncertainty band);
  plots, cli (``fitting calibrate|predict|demo``), bench.
"""
from .measured import MeasuredRun, MeasuredSample, read_run_csv, read_sample  # noqa: F401
