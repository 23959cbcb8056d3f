"""Table and figure of the MLCC runs in this folder (the s*_r*_*.json files of run_variant.py).

    python summarise.py            # prints the table, writes discontinuity.png

Mean +- standard deviation (ddof = 1) over packing seeds, per (cell, heating rate, additive).
"""
import glob
import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def load(folder=HERE):
    return [json.load(open(f)) for f in sorted(glob.glob(os.path.join(folder, "s*_r*_*.json")))]


def table(runs):
    groups = {}
    for r in runs:
        groups.setdefault((r["cell"], r["rate"], r["additive"]), []).append(r)
    rows = []
    for (cell, rate, add), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["seed"])  # values[k] belongs to seeds[k]
        d = np.array([r["discontinuity"] for r in rs])
        g = np.array([r["green"] for r in rs])
        rows.append(dict(cell=cell, rate=rate, additive=add, seeds=[r["seed"] for r in rs], n=len(rs),
                         mean=float(d.mean()), std=float(d.std(ddof=1)) if d.size > 1 else 0.0,
                         green_mean=float(g.mean()), values=d.tolist()))
    return rows


def restrict(row, seeds):
    """The row recomputed over the given seeds only."""
    vals = np.array([v for sd, v in zip(row["seeds"], row["values"]) if sd in seeds])
    return dict(row, seeds=list(seeds), n=int(vals.size), values=vals.tolist(), mean=float(vals.mean()),
                std=float(vals.std(ddof=1)) if vals.size > 1 else 0.0)


def figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for cell, add, mk in (("bt", 0.0, "o-"), ("bt", 0.1, "s--"), ("free", 0.0, "^:")):
        rr = sorted([r for r in rows if r["cell"] == cell and r["additive"] == add], key=lambda r: r["rate"])
        if rr:
            # one curve = one set of seeds: those run at every rate of the curve
            common = sorted(set.intersection(*[set(r["seeds"]) for r in rr]))
            rr = [restrict(r, common) for r in rr]
            label = {"bt": "constrained (BT shrinkage)", "free": "free film"}[cell] + (f", {add:g} BT additive" if add else "")
            ax.errorbar([r["rate"] for r in rr], [100 * r["mean"] for r in rr], yerr=[100 * r["std"] for r in rr],
                        fmt=mk, capsize=3, label=f"{label} (n={rr[0]['n']})")
    # the additive runs against the runs without additive on the same seeds (paired comparison)
    for r in [r for r in rows if r["cell"] == "bt" and r["additive"] > 0]:
        same = [p for p in rows if p["cell"] == "bt" and p["additive"] == 0 and p["rate"] == r["rate"]]
        if same:
            vals = [v for sd, v in zip(same[0]["seeds"], same[0]["values"]) if sd in r["seeds"]]
            if vals:
                ax.plot([r["rate"] * 1.08], [100 * np.mean(vals)], "o", mfc="none", color="C0",
                        label=f"no additive, same seeds {r['seeds']}")
    ax.set_xscale("log")
    ax.set_xticks([5, 10, 20, 50])
    ax.set_xticklabels(["5", "10", "20", "50"])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("heating rate to 1150 °C (K/min)")
    ax.set_ylabel("discontinuity (%)")
    ax.set_title("Ni electrode, 3 diameters (mean ± std over seeds)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    rows = table(load())
    for r in rows:
        print(f"{r['cell']:5s} {r['rate']:5g} K/min additive {r['additive']:g}: "
              f"{100 * r['mean']:.2f} ± {100 * r['std']:.2f} % (seeds {r['seeds']}; green {100 * r['green_mean']:.2f} %; "
              f"values {[round(100 * v, 2) for v in r['values']]})")
    figure(rows, os.path.join(HERE, "discontinuity.png"))
