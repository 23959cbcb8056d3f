"""jaxsinter: differentiable, inertia-free discrete-element simulation of powder sintering in JAX.

The public API (SI units throughout; physics in docs/physics.md):

  packings     Packing, SizeDistribution, generate_packing, generate_porous_packing,
               generate_mlcc_layer, read_particle_csv, read_coordinates (dp3D), save_packing,
               load_packing
  parameters   make_params, params_from_materials, SinterParams, Material, COPPER, NICKEL, ALUMINA
  schedules    Schedule, isothermal, from_segments
  running      simulate, simulate_batch, CellControl, StopCondition, StepOptions, RunResult
  run files    load_run_config, run_to_file, read_run
  errors       InputError

Example (README.md runs the same)::

    import jaxsinter as js
    powder = js.SizeDistribution.lognormal(35.0, 0.35, quantity="diameter", truncate_um=(15.0, 63.0))
    packing = js.generate_packing(powder, n=60, relative_density=0.64, seed=0)
    params = js.params_from_materials([js.COPPER], T_ref_K=1323.0)
    schedule = js.from_segments(773.0, [{"ramp_K_per_min": 20.0, "to_K": 1323.0}, {"hold_s": 3600.0}])
    result = js.simulate(packing, params, schedule, js.CellControl.free(), js.StopCondition(density=0.66))

Layers (each imports only those below it; checked by import-linter, pyproject.toml):

  cli, bench   command lines (``jaxsinter ...``) and benchmarks (``python -m jaxsinter.bench ...``)
  tomo         synthetic tomograms, segmentation, tracking, mean-field analysis
  mlcc         Ni-electrode model, discontinuity metric, process sweeps and their files
  io           dp3D, HDF5 run and packing files, TOML run configurations
  packing      packing generation and compaction
  run          host driver (``simulate``, ``simulate_batch``), run health
  core         contact law, rate problem, time step, parameters, schedules, packings, size distributions
  errors       the exceptions every layer raises (beside it: jax_md_modules, which loads jax-md's
               submodules without its package __init__, and xla_flags, which caps XLA:CPU's
               instruction set at AVX2 so that every x86-64 CPU computes the same bits)
"""
# Double precision before any array exists, because the physics is wrong in float32:
# Delta_b = Omega delta_b D_0b exp(-Q_b/R_g T) / (k_B T) passes through Omega delta_b D_0b = 6e-44
# (Cu), below float32's smallest normal number 1.2e-38, and underflows to 0 (so the damping
# pi a^4 / (8 Delta_b) becomes inf), where float64 gives 2.4e-28 m^6 J^-1 s^-1 at 1323 K; and the
# damping coefficients of one packing span ~17 decades (docs/physics.md §2.5), beyond float32's
# 7 digits in the CG solve. Every submodule is imported after this line.
import jax

jax.config.update("jax_enable_x64", True)

from . import xla_flags as _xla_flags  # noqa: E402

_xla_flags.cap_cpu_isa()  # before jax's CPU backend starts: the same compiled code on every x86-64 CPU

from . import jax_md_modules as _jax_md_modules  # noqa: E402

_jax_md_modules.install()  # before any submodule imports jax-md: its parts load one by one

from .run.control import CellControl, RunResult, StopCondition  # noqa: E402
from .run.simulate import simulate, simulate_batch  # noqa: E402
from . import lazy_exports as _lazy  # noqa: E402

# everything else is imported on first use, so that ``import jaxsinter.io.dp3d`` (or a command
# line) does not load the I/O, packing and configuration layers it does not need
_WHERE = {
    "InputError": "errors", "StepOptions": "core.engine",
    "ALUMINA": "core.params", "COPPER": "core.params", "NICKEL": "core.params", "Material": "core.params",
    "SinterParams": "core.params", "make_params": "core.params", "params_from_materials": "core.params",
    "Packing": "core.particles", "SizeDistribution": "core.size_distribution",
    "Schedule": "core.schedule", "from_segments": "core.schedule", "isothermal": "core.schedule",
    "generate_mlcc_layer": "packing.generate", "generate_packing": "packing.generate",
    "generate_porous_packing": "packing.generate", "read_particle_csv": "packing.generate",
    "read_coordinates": "io.dp3d", "read_run": "io.hdf5", "load_packing": "io.packing_file",
    "save_packing": "io.packing_file", "load_run_config": "io.config", "run_to_file": "io.run_file",
}

__all__, __getattr__, __dir__ = _lazy.lazy_exports(
    __name__, _WHERE, globals(), eager=("CellControl", "RunResult", "StopCondition", "simulate", "simulate_batch"))
