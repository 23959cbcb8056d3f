"""Table and figure of the MLCC runs in this folder (the s*_r*_*.json files of run_variant.py).

    python summarise.py            # prints the table, writes discontinuity.png

Mean +- standard deviation (ddof = 1) over packing seeds, per (cell, heating rate, additive,
additive model). Additive model: "particles" (explicit 0.2 µm BT particles in the film, files
..._a{f}) or "neck" (sub-grid nanoparticles at the Ni-Ni necks, files ..._n{f}); runs without
additive are "none".
"""
import glob
import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def load(folder=HERE, prefix=""):
    """The runs of the 5 um film (prefix ""), or of another size (prefix "L20_": 20 um)."""
    runs = [json.load(open(f)) for f in sorted(glob.glob(os.path.join(folder, prefix + "s*_r*_*.json")))]
    for r in runs:  # runs made before the sub-grid model had explicit particles
        r["additive_model"] = "none" if r["additive"] == 0 else r.get("additive_model", "particles")
    return runs


def sweep_runs(path):
    """The finished variants of a ``jaxsinter sweep`` file (L20.toml's sweeps; a sweep still running
    is read without its file lock) as rows of :func:`table`: constrained film, no additive; green
    = the discontinuity of its first chunk row (the film before any step)."""
    import h5py

    runs = []
    with h5py.File(path, "r", locking=False) as f:
        rates, seeds = f["variants/heating_rate"][()], f["variants/seed"][()]
        for b in range(int(f.attrs["n_variants"])):
            g = f[f"runs/{b}"]
            if not bool(g.attrs["done"]):
                continue
            runs.append(dict(seed=int(seeds[b]), rate=float(rates[b]), cell="bt", additive=0.0, additive_model="none",
                             discontinuity=float(g.attrs["discontinuity"]), green=float(g["chunks/discontinuity"][0]),
                             steps=int(g.attrs["n_steps"]), holes=int(g.attrs["n_holes"])))
    return runs


def run_tag(r):
    """File stem of a run (run_variant.py): s{seed}_r{rate}_{cell}_a{additive} for explicit
    additive particles and for runs without additive, ..._n{additive} for the sub-grid additive."""
    return f"s{r['seed']}_r{r['rate']:g}_{r['cell']}_{'n' if r['additive_model'] == 'neck' and r['additive'] > 0 else 'a'}{r['additive']:g}"


def table(runs):
    groups = {}
    for r in runs:
        groups.setdefault((r["cell"], r["rate"], r["additive"], r["additive_model"]), []).append(r)
    rows = []
    for (cell, rate, add, model), rs in sorted(groups.items()):
        rs = sorted(rs, key=lambda r: r["seed"])  # values[k] belongs to seeds[k]
        d = np.array([r["discontinuity"] for r in rs])
        g = np.array([r["green"] for r in rs])
        rows.append(dict(cell=cell, rate=rate, additive=add, additive_model=model, seeds=[r["seed"] for r in rs], n=len(rs),
                         mean=float(d.mean()), std=float(d.std(ddof=1)) if d.size > 1 else 0.0,
                         green_mean=float(g.mean()), values=d.tolist()))
    return rows


def restrict(row, seeds):
    """The row recomputed over the given seeds only."""
    vals = np.array([v for sd, v in zip(row["seeds"], row["values"]) if sd in seeds])
    return dict(row, seeds=list(seeds), n=int(vals.size), values=vals.tolist(), mean=float(vals.mean()),
                std=float(vals.std(ddof=1)) if vals.size > 1 else 0.0)


def paired_additive(rows):
    """Additive minus no-additive discontinuity on the seeds run both ways, per constrained rate:
    dict(rate, additive, additive_model, seeds, differences, mean, std (ddof 1),
    t = mean / (std / sqrt(n)), n_lower = seeds on which the additive lowers it)."""
    out = []
    for r in [r for r in rows if r["cell"] == "bt" and r["additive"] > 0]:
        same = [p for p in rows if p["cell"] == "bt" and p["additive"] == 0 and p["rate"] == r["rate"]]
        if not same:
            continue
        base = dict(zip(same[0]["seeds"], same[0]["values"]))
        seeds = [sd for sd in r["seeds"] if sd in base]
        diff = np.array([v - base[sd] for sd, v in zip(r["seeds"], r["values"]) if sd in base])
        if diff.size < 2:
            continue
        sd_ = float(diff.std(ddof=1))
        out.append(dict(rate=r["rate"], additive=r["additive"], additive_model=r["additive_model"], seeds=seeds,
                        differences=diff.tolist(), mean=float(diff.mean()), std=sd_,
                        t=float(diff.mean() / (sd_ / np.sqrt(diff.size))), n_lower=int((diff < 0).sum())))
    return out


def film_uncovered(run, folder=HERE):
    """1 - coverage of the electrode plane by every film particle (Ni and BT additive) of the
    run's final packing (its .h5), same pixel as the Ni discontinuity; None without the file."""
    path = os.path.join(folder, run_tag(run) + ".h5")
    if not os.path.exists(path):
        return None
    from jaxsinter.mlcc.discontinuity import discontinuity_from_arrays
    from jaxsinter.io.packing_file import load_packing

    pk = load_packing(path)
    pix = 0.125 * float(pk.radii_m[pk.materials == 0].min())
    return discontinuity_from_arrays(pk.positions_m, pk.radii_m, pk.cell_m, np.ones(pk.n, bool),
                                     pixel_size_m=pix).discontinuity


def figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(5, 3.6))
    curves = (("bt", 0.0, "none", "o-"), ("bt", 0.1, "neck", "D-"), ("bt", 0.1, "particles", "s--"),
              ("free", 0.0, "none", "^:"))
    drawn = set()  # (rate, seeds) whose no-additive mean is on the figure
    for cell, add, model, mk in curves:
        rr = sorted([r for r in rows if r["cell"] == cell and r["additive"] == add and r["additive_model"] == model],
                    key=lambda r: r["rate"])
        if rr:
            # one curve = one set of seeds: those run at every rate of the curve
            common = sorted(set.intersection(*[set(r["seeds"]) for r in rr]))
            rr = [restrict(r, common) for r in rr]
            if cell == "bt" and add == 0:
                drawn |= {(r["rate"], tuple(common)) for r in rr}
            what = {"neck": "at the necks (sub-grid)", "particles": "as 0.2 µm particles"}.get(model, "")
            label = {"bt": "constrained", "free": "free film"}[cell] + (f", {add:g} BT additive {what}" if add else "")
            ax.errorbar([r["rate"] for r in rr], [100 * r["mean"] for r in rr], yerr=[100 * r["std"] for r in rr],
                        fmt=mk, capsize=3, label=f"{label} (n={rr[0]['n']})")
    # the additive runs against the runs without additive on the same seeds (paired comparison)
    for r in [r for r in rows if r["cell"] == "bt" and r["additive"] > 0]:
        same = [p for p in rows if p["cell"] == "bt" and p["additive"] == 0 and p["rate"] == r["rate"]]
        if same and (r["rate"], tuple(r["seeds"])) not in drawn:
            drawn.add((r["rate"], tuple(r["seeds"])))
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
    ax.legend(fontsize=6.5, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    runs = load()
    rows = table(runs)
    for r in rows:
        print(f"{r['cell']:5s} {r['rate']:5g} K/min additive {r['additive']:g} ({r['additive_model']}): "
              f"{100 * r['mean']:.2f} ± {100 * r['std']:.2f} % (seeds {r['seeds']}; green {100 * r['green_mean']:.2f} %; "
              f"values {[round(100 * v, 2) for v in r['values']]})")
    for d in paired_additive(rows):
        print(f"additive {d['additive']:g} ({d['additive_model']}) - none at {d['rate']:g} K/min, seeds {d['seeds']}: "
              f"{100 * d['mean']:+.2f} ± {100 * d['std']:.2f} points (t = {d['t']:.2f}; lower on {d['n_lower']}/"
              f"{len(d['seeds'])}; "
              f"differences {[round(100 * v, 2) for v in d['differences']]})")
    # explicit additive particles cover part of the plane with BT; the sub-grid additive does not
    for r in sorted((r for r in runs if r["cell"] == "bt" and r["rate"] == 5.0 and r["additive_model"] != "neck"),
                    key=lambda r: (r["additive"], r["seed"])):
        u = film_uncovered(r)
        if u is not None:
            print(f"seed {r['seed']} additive {r['additive']:g} ({r['additive_model']}): Ni discontinuity {100 * r['discontinuity']:.2f} %, "
                  f"plane uncovered by the whole film (Ni + additive) {100 * u:.2f} %")
    figure(rows, os.path.join(HERE, "discontinuity.png"))
    # the 20 um x 20 um film (files L20_*), constrained, no additive
    rows20 = table(load(prefix="L20_"))
    for r in rows20:
        print(f"20 um: {r['cell']:5s} {r['rate']:5g} K/min: {100 * r['mean']:.2f} ± {100 * r['std']:.2f} % "
              f"(seeds {r['seeds']}; green {100 * r['green_mean']:.2f} %; values {[round(100 * v, 2) for v in r['values']]})")
    # the heating-rate study's sweeps (L20.toml: films trimmed to one particle count, not the films above)
    for path in sorted(glob.glob(os.path.join(HERE, "L20_r*.h5"))):
        for r in table(sweep_runs(path)):
            print(f"20 um sweep {os.path.basename(path)}: {r['rate']:5g} K/min: {100 * r['mean']:.2f} ± "
                  f"{100 * r['std']:.2f} % (seeds {r['seeds']}; green {100 * r['green_mean']:.2f} %; "
                  f"values {[round(100 * v, 2) for v in r['values']]})")
    by_rate = {r["rate"]: dict(zip(r["seeds"], r["values"])) for r in rows20 if r["cell"] == "bt"}
    if 5.0 in by_rate and 50.0 in by_rate:
        lo, hi = by_rate[5.0], by_rate[50.0]
        print(f"20 um: 5 -> 50 K/min factor per seed {dict((s, round(lo[s] / hi[s], 2)) for s in sorted(set(lo) & set(hi)))}")
