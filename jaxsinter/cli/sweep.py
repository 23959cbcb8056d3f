"""``jaxsinter sweep CONFIG.toml --vary heating_rate=5,10,20,50 --vary bt_additive=0,0.1 --seeds 3 --out SWEEP.h5``.

Runs :func:`jaxsinter.mlcc.sweep.run_sweep` (all variants of equal particle count in one
batched ``simulate_batch`` call), writing the HDF5 file as it runs (every chunk of every
variant; ``--resume`` continues a killed sweep, :mod:`jaxsinter.mlcc.sweep_file`) and, with ``--plot PNG``, the
discontinuity-against-heating-rate figure (mean +- std over seeds). Prints one line per
variant group (mean +- std of the discontinuity). Exit status 0 on success, 2 on bad input.
"""
from __future__ import annotations

import sys

from ..errors import ArgumentParser, InputError


def build_parser() -> ArgumentParser:
    ap = ArgumentParser(prog="jaxsinter sweep", description="MLCC electrode sweep (batched variants).")
    ap.add_argument("config", help="base TOML config (sections packing, schedule, model, numerics)")
    ap.add_argument("--vary", action="append", default=[], metavar="NAME=V1,V2,...",
                    help="parameter to vary (repeatable), e.g. heating_rate=5,10,20,50 or bt_additive=0,0.1 "
                         "(BT volume fraction of the Ni-layer solids; sub-grid at the Ni-Ni necks unless "
                         "[packing] additive_model = \"particles\")")
    ap.add_argument("--seeds", type=int, default=1, help="packing seeds per variant (default 1)")
    ap.add_argument("--out", required=True, help="output HDF5 file")
    ap.add_argument("--plot", default=None, help="write the discontinuity figure to this PNG")
    ap.add_argument("--sequential", action="store_true", help="run variants one after another (reference)")
    ap.add_argument("--no-shard", action="store_true", help="do not shard the variant axis over devices")
    ap.add_argument("--resume", action="store_true",
                    help="continue a killed sweep from --out (on the films stored in it; finished variants are "
                         "kept, running ones restart from their last chunk)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    ap.add_argument("--progress", action="store_true")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..mlcc import sweep

    try:
        cfg = sweep.load_config(args.config)
        vary = sweep.parse_vary(args.vary)
        res = sweep.run_sweep(cfg, vary, args.seeds, batch=not args.sequential, shard=not args.no_shard,
                              progress=args.progress, out_path=args.out, resume=args.resume,
                              overwrite=args.overwrite)
        if args.plot:
            x = "heating_rate" if "heating_rate" in vary else (list(vary)[0] if vary else None)
            if x is not None:
                sweep.plot_sweep(res, args.plot, x=x)
    except (InputError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for row in res.summary():
        keys = ", ".join(f"{k}={row[k]:g}" for k in vary)
        print(f"{keys or 'base'}: discontinuity {100 * row['mean']:.2f} ± {100 * row['std']:.2f} % (n={row['n']})")
    print(f"{len(res.variants)} runs in {res.n_batches} batch(es), {res.wall_s:.1f} s -> {args.out}")
    return 0


def plot_main(argv=None) -> int:
    """``jaxsinter sweep-plot A.h5 [B.h5 ...] --out FIG.png [--x heating_rate] [--group bt_additive]``:
    merge sweep files (:func:`jaxsinter.mlcc.sweep.merge_sweeps`), print mean +- std per group, plot."""
    ap = ArgumentParser(prog="jaxsinter sweep-plot")
    ap.add_argument("files", nargs="+", help="sweep HDF5 files from `jaxsinter sweep`")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--x", default="heating_rate")
    ap.add_argument("--group", default=None)
    args = ap.parse_args(argv)
    from ..mlcc import sweep

    try:
        data = sweep.merge_sweeps([sweep.read_sweep_h5(f) for f in args.files])
        names = [args.x] + ([args.group] if args.group else [n for n in data["vary"] if n != args.x][:1])
        for row in sweep.summarise_arrays(data["variants"], data["results"]["discontinuity"], names):
            keys = ", ".join(f"{k}={row[k]:g}" for k in names)
            print(f"{keys}: discontinuity {100 * row['mean']:.2f} ± {100 * row['std']:.2f} % (n={row['n']})")
        sweep.plot_sweep(data, args.out, x=args.x, group=args.group)
    except (InputError, FileNotFoundError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
