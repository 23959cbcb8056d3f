"""Command line: ``jaxsinter simulate | plot | pack | sweep | sweep-plot | tomo``."""
from __future__ import annotations

import sys

from ..errors import ArgumentParser, InputError


def _configure_jax():
    """float64 (the physics needs it) and the compilation cache of the command lines."""
    import jax

    from ..run.compilation_cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)
    enable_compilation_cache()


def _simulate(args) -> int:
    from ..io.config import load_run_config, run_config_from_dp3d
    from ..io.run_file import run_to_file

    if (args.config is None) == (args.dp3d is None):
        raise InputError("CONFIG.toml | --dp3d", [args.config, args.dp3d], "give either CONFIG.toml or --dp3d INPUT_FILE")
    if args.dp3d:
        cfg = run_config_from_dp3d(args.dp3d, until=args.until)
    else:
        if args.until:
            raise InputError("--until", args.until, "is for dp3D inputs; put the stop condition in [stop] of the TOML")
        cfg = load_run_config(args.config)
    res = run_to_file(cfg, args.out, resume=args.resume, overwrite=args.overwrite, progress=not args.quiet)
    o = res.observables
    print(f"{args.out}: {res.n_steps} steps, t = {o['time_s'][-1]:.6g} s, "
          f"relative density {o['relative_density'][0]:.4f} -> {o['relative_density'][-1]:.4f}")
    return 0


def _plot(args) -> int:
    from .plot import plot_densification

    print(plot_densification(args.run, args.out))
    return 0


def main(argv=None) -> int:
    """Run one command; bad input (any subcommand) ends with one line on stderr and exit status 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    _configure_jax()
    try:
        return _dispatch(argv)
    except (InputError, OSError) as e:  # OSError: a file that cannot be read or written
        print(f"error: {e}", file=sys.stderr)
        return 2


def _dispatch(argv) -> int:
    if argv and argv[0] == "tomo":
        from ..tomo.cli import main as tomo_main
        return tomo_main(argv[1:])
    if argv and argv[0] == "pack":
        from .pack import main as pack_main
        return pack_main(argv[1:])
    if argv and argv[0] == "sweep-plot":
        from .sweep import plot_main
        return plot_main(argv[1:])
    if argv and argv[0] == "sweep":
        from .sweep import main as sweep_main
        return sweep_main(argv[1:])
    ap = ArgumentParser(prog="jaxsinter", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sp = sub.add_parser("simulate", help="run a sintering simulation, writing an HDF5 run file")
    sp.add_argument("config", nargs="?", help="TOML run configuration (see jaxsinter.io.config)")
    sp.add_argument("--dp3d", help="a dp3D sintering input file instead of a TOML configuration")
    sp.add_argument("--until", help="stop condition for dp3D inputs without one, e.g. 'density>=0.90'")
    sp.add_argument("--out", required=True, help="run file (.h5)")
    sp.add_argument("--resume", action="store_true", help="continue a killed run from its last frame")
    sp.add_argument("--overwrite", action="store_true", help="replace an existing run file")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(func=_simulate)
    pp = sub.add_parser("plot", help="densification curve of a run file as PNG")
    pp.add_argument("run")
    pp.add_argument("--out", help="PNG path (default: RUN.png)")
    pp.set_defaults(func=_plot)
    sub.add_parser("pack", help="generate a packing (jaxsinter pack CONFIG.toml --out PACK.h5)")
    sub.add_parser("sweep", help="batched MLCC sweep (jaxsinter sweep CONFIG.toml --vary ... --out SWEEP.h5)")
    sub.add_parser("sweep-plot", help="discontinuity figure of one or more sweep files (merged)")
    sub.add_parser("tomo", help="tomography: jaxsinter tomo render|segment|track|analyse (see jaxsinter.tomo.cli)")
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
