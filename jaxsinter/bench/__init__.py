"""Benchmarks: ``python -m jaxsinter.bench {engine,packing,sweep,tomo,film} [--json FILE]``; the calibration
benchmark is ``python -m fitting.bench [--json FILE]`` (jaxsinter never imports fitting).

Speed and memory are measured here, never in timed tests. Each benchmark reports the machine it
ran on; compare ratios measured in one run only (these machines are shared and noisy).
"""
from __future__ import annotations

import json
import os
import platform
import sys

from ..errors import ArgumentParser


def machine() -> dict:
    import jax

    return {"platform": platform.platform(), "cpu_count": os.cpu_count(), "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()], "python": sys.version.split()[0],
            "xla_flags": os.environ.get("XLA_FLAGS", "")}  # the instruction-set cap (jaxsinter.xla_flags) among them


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    ap = ArgumentParser(prog="python -m jaxsinter.bench")
    ap.add_argument("which", choices=["engine", "packing", "sweep", "tomo", "film"])
    ap.add_argument("--json", help="write the results to this JSON file")
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--batch-sizes", default=None, help="sweep: comma-separated batch sizes (default 8,32)")
    ap.add_argument("--packing", default=None,
                    help="sweep: saved film (HDF5) instead of generating one (python -m jaxsinter.bench.sweep "
                         "--save-packing FILE writes one)")
    args = ap.parse_args(argv)
    if args.which == "engine":
        from .engine import run
        out = run(quick=args.quick)
    elif args.which == "packing":
        from .packing import run
        out = run(sizes=(400, 1000) if args.quick else (4000, 32000))
    elif args.which == "film":
        from .film import run
        out = run(lateral_um=10.0 if args.quick else 20.0)
    elif args.which == "tomo":
        from .tomo import run
        out = run(sizes=(128, 256) if args.quick else (256, 512))
    else:
        from .sweep import run
        sizes = tuple(int(x) for x in args.batch_sizes.split(",")) if args.batch_sizes else (
            (2, 4) if args.quick else (8, 32))
        out = run(batch_sizes=sizes, n_particles=230 if args.quick else 2000, packing_path=args.packing)
    out = {"benchmark": args.which, "machine": machine(), **out}
    text = json.dumps(out, indent=2, default=float)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    return 0

