"""XLA:CPU compiled for AVX2 on every x86-64 CPU, so that one input gives one result on any of them.

XLA:CPU compiles for the widest vector instructions of the CPU it runs on, so an AVX-512 CPU adds
and fuses in another order than an AVX2 one and the last bits of a sum differ. The packer's
compaction and a sintering run's contact events are chaotic in those bits. Measured on an AVX-512
CPU (AMD EPYC, jaxlib 0.10.2) against the AVX2 CPUs the tests, data and stored studies were made
on: the 20 µm MLCC film of seed 0 came out with positions up to 20 µm from the stored one; the
porous prediction of tests/test_fitting_representative.py had RMS 0.0042 instead of 0.0033 (its bound is
0.004); the size-ratio-8 copper powder of tests/test_size_ratio.py took 1 548 steps to density
0.70 instead of at most twice the monodisperse 695. With the instruction set capped at AVX2 (every x86-64 CPU
since 2013 has it) the same CPU packed that film to the stored positions bit for bit
(``tests/test_reproducible.py``). What it costs there, bench row (b) (``cost_rows``, the dp3D
packing tiled, float64): nothing at N = 3 200 on one core (capped 4.41 / 4.16 µs per
particle-step against native 5.19 / 4.65, run side by side with the cores swapped), but at
N = 25 600 on two cores the capped code took 7.40 / 7.08 µs against 6.28 / 5.76 native (runs
alternated in one session): about 1.2x. A user who wants the host's own instructions sets a cap
of their own (``XLA_FLAGS=--xla_cpu_max_isa=AVX512``), and gives up bitwise agreement with other
CPUs.

The cap is set in ``XLA_FLAGS`` when jaxsinter is imported, before jax's CPU backend starts (jax
reads the flags then). A cap the user set (any ``--xla_cpu_max_isa``) is kept. Where the backend
started before jaxsinter was imported, the cap cannot take effect and a warning says so.

Not covered: numpy's own SIMD kernels (radii drawn on the host may differ by 1-2 ulp), XLA's
YNNPACK fusions (they split large reductions by the size of their thread pool, so one core and two
can differ), and other architectures (aarch64 compiles its own code).
"""
from __future__ import annotations

import os
import platform
import warnings

MAX_ISA_FLAG = "--xla_cpu_max_isa=AVX2"


def is_x86_64(machine: str | None = None) -> bool:
    """True on an x86-64 CPU (``platform.machine()`` unless ``machine`` is given)."""
    return (machine or platform.machine()).lower() in ("x86_64", "amd64")


def _backend_started() -> bool:
    from jax._src import xla_bridge

    return bool(getattr(xla_bridge, "_backends", None))


def cap_cpu_isa(environ=os.environ, machine: str | None = None, backend_started=_backend_started) -> bool:
    """Add ``MAX_ISA_FLAG`` to ``environ["XLA_FLAGS"]`` on x86-64 unless a cap is set already;
    True where it was added."""
    if not is_x86_64(machine):
        return False
    flags = environ.get("XLA_FLAGS", "")
    if "xla_cpu_max_isa" in flags:
        return False
    if backend_started():
        warnings.warn("jaxsinter: jax's CPU backend started before jaxsinter was imported, so XLA compiles "
                      "for this CPU's own instruction set and results may differ in their last bits from "
                      f"other x86-64 CPUs; set XLA_FLAGS={MAX_ISA_FLAG} before starting Python to avoid it",
                      RuntimeWarning, stacklevel=3)
        return False
    environ["XLA_FLAGS"] = f"{flags} {MAX_ISA_FLAG}".strip()
    return True
