"""Sweep plumbing, and batched / sharded sweeps equal to sequential runs (float64)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxsinter.mlcc import sweep
from jaxsinter.errors import InputError

# A short run (80 steps from 1000 degC) of the default film (neck moments on, the sweep default):
# long enough for Ni contacts to open under the BT constraint and for the discontinuity to move
# (the test checks both, so that the comparison covers what a sweep reports).
# XLA does not evaluate a vmapped program bitwise like the unbatched one (the matvec differs in
# the last bit), so the comparison needs solves converged far below 1e-10 (cg_tol 1e-12): an
# unconverged CG (fixed iterations) amplifies those last-bit differences to 1e-8 in the spins of
# loosely bonded particles after a single step (measured), which measures the solver, not the
# batching. Without the neck moments (free rolling, resisted by the 1e-9 regularisation alone)
# positions differed by 4.1e-9 even at cg_tol 1e-12; with them by 5.4e-13 (measured, 40 steps).
EQ_CFG = {"schedule": {"T_start_C": 1000.0, "T_end_C": 1150.0},
          "numerics": {"chunk_steps": 20, "cg_tol": 1e-12, "max_steps": 80}}
EQ_VARY = {"heating_rate": [20.0, 50.0]}


def test_parse_and_build_variants():
    vary = sweep.parse_vary(["heating_rate=5,10,20,50", "bt_additive_volume_fraction=0,0.1"])
    assert vary == {"heating_rate": [5.0, 10.0, 20.0, 50.0], "bt_additive": [0.0, 0.1]}
    cfg = sweep.load_config()
    v = sweep.build_variants(cfg, vary, seeds=3)
    assert len(v) == 24
    assert {x.seed for x in v} == {0, 1, 2}
    assert v[0].config["schedule"]["heating_rate"] == 5.0 and v[-1].config["packing"]["bt_additive"] == 0.1
    with pytest.raises(InputError):
        sweep.parse_vary(["heating_rate"])
    with pytest.raises(InputError):
        sweep.build_variants(cfg, {"no_such_param": [1.0]})
    with pytest.raises(InputError):
        sweep.load_config({"schedule": {"heating_rat": 5}})


def test_sub_grid_additive_variants_share_the_film_and_one_batch():
    """additive_model "neck" (default): bt_additive changes the Ni-Ni law, not the packing, so an
    additive sweep is one batch; "particles" puts BT particles in the film."""
    import jax

    jax.config.update("jax_enable_x64", True)
    cfg = sweep.load_config({**SMALL_CFG, "numerics": {**SMALL_CFG["numerics"], "max_steps": 10}})
    assert cfg["packing"]["additive_model"] == "neck"
    explicit = sweep.load_config({**SMALL_CFG, "packing": {**SMALL_CFG["packing"], "additive_model": "particles"}})
    film_keys = [{sweep._packing_key(x.config) for x in sweep.build_variants(c, {"bt_additive": [0.0, 0.1]})}
                 for c in (cfg, explicit)]
    assert len(film_keys[0]) == 1 and len(film_keys[1]) == 2  # one film for "neck", two for "particles"
    res = sweep.run_sweep(cfg, {"bt_additive": [0.0, 0.1]}, batch=True, shard=False, track=False)
    assert res.n_batches == 1 and list(res.n_steps) == [10, 10]
    assert not any(np.any(p.materials == 1) for p in res.final_packings)
    r0, r1 = res._results
    # the slower Ni-Ni law takes longer steps (the step follows the neck growth per step)
    assert r1.observables["time_s"][-1] > 1.05 * r0.observables["time_s"][-1]
    with pytest.raises(InputError, match="additive_model"):
        sweep.load_config({"packing": {"additive_model": "nanoparticles"}})
    with pytest.raises(InputError):
        sweep.load_config({"model": {"neck_additive_volume_fraction": 0.1}})  # set by [packing] bt_additive


def test_default_config_file_loads():
    cfg = sweep.load_config(os.path.join(os.path.dirname(__file__), "..", "data_synthetic", "mlcc_sweep.toml"))
    assert cfg["model"]["cell"] == "bt"


def _assert_equal_runs(d):
    # every quantity relative to its own scale (sweep.relative_difference): per-step observables
    # (time, density, strains, contacts, opened contacts), discontinuity and film density: 1e-10;
    # the cell: 1e-10. Particle positions: 1e-6 of the smallest radius, far below the R_min / 8
    # pixel of the discontinuity. Once contacts have opened, a particle held by its last small
    # neck amplifies the last-bit differences of the vmapped matvec: 5.4e-13 (fractional) after 40
    # steps, 2.8e-9 (about 1e-14 m, 1e-7 R_min, in a 5 um cell) after 80 (measured).
    assert d["observables"] < 1e-10, d
    assert d["discontinuity"] < 1e-10 and d["final_density"] < 1e-10, d
    assert d["cell"] < 1e-10 and d["positions_over_min_radius"] < 1e-6, d


def test_relative_difference_is_on_each_quantity_own_scale():
    small = np.array([1e-6, 2e-6])
    assert sweep.relative_difference(small, small * (1 + 1e-3)) == pytest.approx(1e-3)
    assert sweep.relative_difference(np.zeros(3), np.zeros(3)) == 0.0
    assert sweep.relative_difference(np.zeros(3), np.full(3, 1e-30)) == np.inf
    assert sweep.relative_difference(np.zeros(3), np.zeros(4)) == np.inf


# One process with two host devices runs the three ways once (a sharded batch, an unsharded batch
# and the variants one after another) and writes the unsharded batch to a sweep file.
EQ_SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
assert len(jax.devices()) == 2, jax.devices()
from jaxsinter.mlcc import sweep
cfg = sweep.load_config(json.loads(sys.argv[1]))
vary = json.loads(sys.argv[2])
sharded = sweep.run_sweep(cfg, vary, seeds=1, batch=True, shard=True)
batched = sweep.run_sweep(cfg, vary, seeds=1, batch=True, shard=False)
seq = sweep.run_sweep(cfg, vary, seeds=1, batch=False)
sweep.write_sweep_h5(sys.argv[3], batched)
print("JSON" + json.dumps(dict(
    sharded=dict(sweep.max_difference(sharded, seq), is_sharded=sharded.sharded),
    batched=dict(sweep.max_difference(batched, seq), is_sharded=batched.sharded),
    n_batches=[batched.n_batches, seq.n_batches], n_steps=[batched.n_steps.tolist(), seq.n_steps.tolist()],
    final_T=[float(r.observables["temperature_K"][-1]) for r in batched._results],
    n_opened=seq.n_opened.tolist(), discontinuity=seq.discontinuity.tolist(),
    green=[float(x["discontinuity"][0]) for x in seq.series])))
"""


@pytest.mark.slow
def test_batched_and_sharded_sweeps_equal_sequential(tmp_path):
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    root = os.path.join(os.path.dirname(__file__), "..")
    path = tmp_path / "s.h5"
    cp = subprocess.run([sys.executable, "-c", EQ_SCRIPT, json.dumps(EQ_CFG), json.dumps(EQ_VARY), str(path)],
                        capture_output=True, text=True, cwd=root, env=env, timeout=1200)
    assert cp.returncode == 0, cp.stderr[-3000:]
    d = json.loads([ln for ln in cp.stdout.splitlines() if ln.startswith("JSON")][-1][4:])
    assert d["sharded"].pop("is_sharded") is True and d["batched"].pop("is_sharded") is False
    _assert_equal_runs(d["sharded"])
    _assert_equal_runs(d["batched"])
    assert d["n_batches"] == [1, 2] and d["n_steps"] == [[80, 80], [80, 80]]
    # not vacuous: the two variants differ (different heating rates), contacts have opened and
    # the discontinuity has moved from its green value in every variant
    assert abs(d["final_T"][0] - d["final_T"][1]) > 1e-3
    assert min(d["n_opened"]) >= 1, d["n_opened"]
    assert all(x != g for x, g in zip(d["discontinuity"], d["green"])), (d["discontinuity"], d["green"])
    back = sweep.read_sweep_h5(path)
    assert np.allclose(back["variants"]["heating_rate"], [20.0, 50.0])
    assert np.allclose(back["results"]["discontinuity"], d["discontinuity"], rtol=1e-10, atol=0)
    sweep.plot_sweep(back, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 0


def test_merge_sweeps_fills_unvaried_names_from_the_base_config():
    cfg = sweep.load_config({"packing": {"bt_additive": 0.1}})

    def fake(vary, variants, disc, c):
        B = len(disc)
        res = {k: np.zeros(B) for k in ("final_density", "n_holes", "n_opened", "n_steps", "theta_ni")}
        res["discontinuity"] = np.asarray(disc)
        return dict(vary=vary, config=c, variants=variants, results=res, holes=[np.zeros(0)] * B, series={})

    a = fake({"heating_rate": [5.0, 50.0]}, {"heating_rate": np.array([5.0, 50.0]), "seed": np.array([0, 0])},
             [0.06, 0.01], sweep.load_config())
    b = fake({"heating_rate": [5.0]}, {"heating_rate": np.array([5.0]), "seed": np.array([1])}, [0.04], cfg)
    m = sweep.merge_sweeps([a, b])
    assert m["vary"] == {"heating_rate": [5.0, 50.0]}
    assert list(m["results"]["discontinuity"]) == [0.06, 0.01, 0.04] and list(m["variants"]["seed"]) == [0, 0, 1]
    m2 = sweep.merge_sweeps([b, fake({"bt_additive": [0.0]}, {"bt_additive": np.array([0.0]), "seed": np.array([2])},
                                     [0.05], sweep.load_config())])
    assert list(m2["variants"]["bt_additive"]) == [0.1, 0.0]  # b's base config gives its additive
    assert list(m2["variants"]["heating_rate"]) == [5.0, 10.0]  # the default config's rate
    with pytest.raises(InputError):
        sweep.merge_sweeps([])
    explicit = sweep.load_config({"packing": {"bt_additive": 0.1, "additive_model": "particles"}})
    with pytest.raises(InputError, match="additive_model"):
        sweep.merge_sweeps([b, fake(b["vary"], b["variants"], [0.05], explicit)])


# A 107-particle film, 3 chunks of 10 steps per variant (fast).
SMALL_CFG = {"packing": {"lateral_size_um": 3.5}, "schedule": {"T_start_C": 1000.0, "T_end_C": 1150.0},
             "numerics": {"chunk_steps": 10, "cg_tol": 1e-10, "max_steps": 30}}


class _Killed(Exception):
    """Stands for a process killed in the middle of a sweep."""


def _no_packing(*args, **kw):
    raise AssertionError("a resumed sweep generated a packing instead of reading the stored one")


def _resume_regenerates_and_stores_missing_packings(path, cfg, vary, batch):
    """A file written before packings were stored (its packing groups deleted here) resumes by
    regenerating the packings, checking them against its digests and storing them; a digest
    that does not match is refused, naming the variant."""
    import shutil

    import h5py

    from jaxsinter.mlcc.sweep_file import stored_packings

    old = path.with_name("old.h5")
    shutil.copy(path, old)
    stored = stored_packings(old, 2)
    with h5py.File(old, "r+") as f:
        for b in ("0", "1"):
            del f["runs"][b]["packing"]
    assert stored_packings(old, 2) is None
    sweep.run_sweep(cfg, vary, batch=batch, shard=False, out_path=old, resume=True)
    again = stored_packings(old, 2)
    for a, b in zip(again, stored):
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
        np.testing.assert_array_equal(a.radii_m, b.radii_m)
    with h5py.File(old, "r+") as f:
        del f["runs"]["0"]["packing"]
        f["runs"]["0"].attrs["packing_sha256"] = "0" * 64
    with pytest.raises(InputError, match="packing of variant 0"):
        sweep.run_sweep(cfg, vary, batch=batch, shard=False, out_path=old, resume=True)


@pytest.mark.parametrize("batch", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["sequential", "batched"])
def test_killed_sweep_resumes_from_its_file(tmp_path, monkeypatch, batch):
    import jax

    from jaxsinter.mlcc.sweep_file import SweepFile

    jax.config.update("jax_enable_x64", True)
    cfg = sweep.load_config(SMALL_CFG)
    vary = {"heating_rate": [20.0, 50.0]}
    full = sweep.run_sweep(cfg, vary, batch=batch, shard=False, out_path=tmp_path / "full.h5")
    back = sweep.read_sweep_h5(tmp_path / "full.h5")
    assert back["complete"] and np.array_equal(back["results"]["discontinuity"], full.discontinuity)
    assert len(full.series[1]["time_s"]) == 31  # 30 steps + the final state
    _resume_regenerates_and_stores_missing_packings(tmp_path / "full.h5", cfg, vary, batch)

    # "kill" the sweep while it writes the checkpoint of variant 1's second chunk (its rows and
    # the first field of the state are written): run one after another, variant 0 has finished
    # by then; batched, both variants have run two of their three chunks
    from jaxsinter.mlcc import sweep_file

    real, real_overwrite = SweepFile.write_chunk, sweep_file.overwrite
    calls = []

    def dying(self, b, *args, **kw):
        calls.append(b)
        dies = b == 1 and calls.count(1) == 2
        fields = []

        def overwrite_then_die(group, name, value):
            real_overwrite(group, name, value)
            fields.append(name)
            if dies and len(fields) == 1:
                self.f.flush()
                raise _Killed

        monkeypatch.setattr(sweep_file, "overwrite", overwrite_then_die)
        real(self, b, *args, **kw)

    path = tmp_path / "killed.h5"
    monkeypatch.setattr(SweepFile, "write_chunk", dying)
    with pytest.raises(_Killed):
        sweep.run_sweep(cfg, vary, batch=batch, shard=False, out_path=path)
    monkeypatch.undo()
    part = sweep.read_sweep_h5(path)
    assert not part["complete"] and list(part["results"]["done"]) == [not batch, False]
    import h5py

    with h5py.File(path, "r") as f:  # the running variant keeps its checkpoints, a finished one has none
        assert "checkpoint_0" in f["runs/1"]
        assert any(k.startswith("checkpoint") for k in f["runs/0"]) == batch
    assert np.isnan(part["results"]["discontinuity"][1])
    if not batch:
        assert part["results"]["discontinuity"][0] == full.discontinuity[0]
        merged = sweep.merge_sweeps([part])  # a partial file plots its finished variants
        assert list(merged["variants"]["heating_rate"]) == [20.0]

    with pytest.raises(InputError, match="--resume"):
        sweep.run_sweep(cfg, vary, batch=batch, out_path=path)
    other = sweep.load_config({**SMALL_CFG, "numerics": {**SMALL_CFG["numerics"], "cg_tol": 1e-8}})
    with pytest.raises(InputError, match="resume: config"):
        sweep.run_sweep(other, vary, batch=batch, out_path=path, resume=True)

    calls.clear()

    def counting(self, b, *args, **kw):
        calls.append(b)
        real(self, b, *args, **kw)

    monkeypatch.setattr(SweepFile, "write_chunk", counting)
    monkeypatch.setattr(sweep, "make_packing", _no_packing)  # resume reads the stored packings
    res = sweep.run_sweep(cfg, vary, batch=batch, shard=False, out_path=path, resume=True)
    monkeypatch.undo()
    # a finished variant is not run again; a running one resumes from its last complete
    # checkpoint (variant 1: after its first chunk; batched, variant 0 after its second)
    assert calls.count(1) == 2 and calls.count(0) == (1 if batch else 0), calls
    assert list(res.n_steps) == list(full.n_steps) == [30, 30]
    for v in (0, 1):
        a, b = res.series[v], full.series[v]
        assert len(a["time_s"]) == len(b["time_s"]) and np.all(np.diff(a["time_s"]) > 0)
        # the rows before the kill are kept as computed; the resumed chunk restarts the CG warm
        # start from zero, so it agrees to the solver tolerance (cg_tol 1e-10), not
        # necessarily bitwise (measured: identical, the warm start rarely beats x = 0 here)
        np.testing.assert_array_equal(a["time_s"][:10], b["time_s"][:10])
        for k in ("time_s", "strain_xx", "temperature_K"):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(res.final_packings[v].positions_m, full.final_packings[v].positions_m,
                                   rtol=0, atol=1e-8 * float(full.final_packings[v].radii_m.min()))
    np.testing.assert_allclose(res.discontinuity, full.discontinuity, rtol=0, atol=1e-6)
    done = sweep.read_sweep_h5(path)
    assert done["complete"] and np.array_equal(done["results"]["n_steps"], [30, 30])
    with h5py.File(path, "r") as f:
        assert not [k for b in ("0", "1") for k in f["runs"][b] if k.startswith("checkpoint")]
        assert f["runs/0/observables/time_s"].compression == "gzip"


def test_sweep_command_line_writes_plots_and_resumes(tmp_path, capsys):
    from jaxsinter.cli.sweep import main

    cfg = tmp_path / "film.toml"
    cfg.write_text('[packing]\nlateral_size_um = 3.5\n[schedule]\nT_start_C = 1000.0\n'
                   '[numerics]\nchunk_steps = 5\nmax_steps = 10\n')
    out, png = tmp_path / "s.h5", tmp_path / "s.png"
    args = [str(cfg), "--vary", "heating_rate=20,50", "--out", str(out), "--plot", str(png)]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "heating_rate=20: discontinuity" in first and png.stat().st_size > 0
    data = sweep.read_sweep_h5(out)
    assert data["complete"] and list(data["results"]["n_steps"]) == [10, 10]
    assert main(args) == 2  # an existing file is neither overwritten nor silently resumed
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 0  # everything finished: read back, nothing run
    again = capsys.readouterr().out
    assert again.splitlines()[:2] == first.splitlines()[:2]
    np.testing.assert_array_equal(sweep.read_sweep_h5(out)["results"]["discontinuity"],
                                  data["results"]["discontinuity"])


def test_ni_thickness_axis_sets_the_layer_thickness():
    """``[packing] ni_thickness`` (number-mean Ni diameters) is a sweep axis: the films it builds
    are as thick as asked, measured from the particle positions (z extent of the spheres); the
    green layer's surface roughness adds about one diameter to the measured extent of both (measured
    at 3.5 µm: 3.78 and 5.53 mean diameters, a difference of 1.76 for the 2 asked)."""
    cfg = sweep.load_config({"packing": {"lateral_size_um": 3.5}})
    variants = sweep.build_variants(cfg, sweep.parse_vary(["ni_thickness_diameters=2,4"]))
    assert [v.config["packing"]["ni_thickness"] for v in variants] == [2.0, 4.0]
    h = []
    for v in variants:
        p = sweep.make_packing(v.config)
        z, r = p.positions_m[:, 2], p.radii_m
        h.append((np.max(z + r) - np.min(z - r)) / (2 * r.mean()))  # in mean diameters
    print("film z extent (mean diameters):", h)
    assert h[1] - h[0] == pytest.approx(2.0, abs=0.5)
    with pytest.raises(InputError, match="ni_thickness"):
        sweep.make_packing(sweep.load_config({"packing": {"ni_thickness": -1.0}}))


def test_the_step_rule_keys_reach_the_step_options_and_default_to_the_engines():
    """numerics.delta_floor_fraction and gaps_close_freely set the sweep's step rule (the MLCC
    study's is 0.05 and true); unset, they are the engine's defaults; a value of the wrong kind is
    an InputError naming the key."""
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.mlcc import model as mlcc

    film = mlcc.make_film(seed=0, lateral_size_um=3.0, ni_thickness_diameters=2.0)
    base = sweep.load_config({"packing": {"lateral_size_um": 3.0, "ni_thickness": 2.0}})
    default = sweep._SweepRuns.of(sweep.build_variants(base, {}), [film], base["numerics"]).options
    assert (default.delta_floor_fraction, default.gaps_close_freely) == (
        StepOptions().delta_floor_fraction, StepOptions().gaps_close_freely)
    study = mlcc.study_step_options()
    cfg = sweep.load_config({"packing": {"lateral_size_um": 3.0, "ni_thickness": 2.0},
                             "numerics": {"delta_floor_fraction": study.delta_floor_fraction,
                                          "gaps_close_freely": study.gaps_close_freely}})
    opts = sweep._SweepRuns.of(sweep.build_variants(cfg, {}), [film], cfg["numerics"]).options
    assert (opts.delta_floor_fraction, opts.gaps_close_freely) == (0.05, True)
    with pytest.raises(InputError, match="numerics.gaps_close_freely"):
        sweep.load_config({"numerics": {"gaps_close_freely": "yes"}})
    with pytest.raises(InputError, match="numerics.delta_floor_fraction"):
        sweep.load_config({"numerics": {"delta_floor_fraction": True}})


def test_coarse_box_diameters_reach_the_step_options_of_the_batch():
    """numerics.coarse_box_diameters sets the CG coarse correction of the sweep's runs (the boxes of
    mlcc.film_coarse_bins of its films); 0, the default, leaves it off; a bad value or films of
    different width (which need different grids) is an InputError naming the key."""
    from jaxsinter.mlcc import model as mlcc

    films = [mlcc.make_film(seed=s, lateral_size_um=3.0, ni_thickness_diameters=2.0) for s in (0, 1)]
    num = lambda d: sweep.load_config({"numerics": {"coarse_box_diameters": d}})["numerics"]  # noqa: E731
    assert sweep.load_config()["numerics"]["coarse_box_diameters"] == 0.0
    assert sweep._coarse_bins(films, num(0.0)["coarse_box_diameters"]) == ()
    assert sweep._coarse_bins(films, num(1.0)["coarse_box_diameters"]) == mlcc.film_coarse_bins(films[0], 1.0)
    assert mlcc.film_coarse_bins(films[0], 1.0)[0] >= 2  # a grid, not one box
    cfg = sweep.load_config({"packing": {"lateral_size_um": 3.0, "ni_thickness": 2.0},
                             "numerics": {"coarse_box_diameters": 1.0}})
    runs = sweep._SweepRuns.of(sweep.build_variants(cfg, {}), films[:1], cfg["numerics"])
    assert runs.options.coarse_bins == mlcc.film_coarse_bins(films[0], 1.0)
    with pytest.raises(InputError, match="coarse_box_diameters"):
        sweep._coarse_bins(films, -1.0)
    wide = mlcc.make_film(seed=0, lateral_size_um=6.0, ni_thickness_diameters=2.0)
    with pytest.raises(InputError, match="different box grids"):
        sweep._coarse_bins([films[0], wide], 1.0)
