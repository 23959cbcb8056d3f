"""The master-curve cache never serves a curve made with other settings (fast; no engine run).

The key must change with every option that changes a master curve (each field of
jaxsinter.core.engine.StepOptions, stop density, particle count, contact parameters, packing
description, seed) and with the code and library versions; it must not change with the working
directory. A stale file that carries other key material is never served.
"""
import dataclasses
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from fitting import model as mdl
from fitting import production as prod
from jaxsinter.core.engine import StepOptions

META = dict(sample="s", size_distribution=dict(kind="lognormal", quantity="diameter", median_um=0.3, sigma=0.3,
                                               truncate_um=[0.12, 0.75]),
            initial_relative_density=0.587, formers=None)
BASE = prod.EngineSettings(n_particles=100)


def _perturbed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if value == float("inf"):
        return 1e3
    return value * 2 if value else 0.5


@pytest.mark.parametrize("field", StepOptions._fields)
def test_every_step_option_changes_the_key(field):
    o = BASE.options
    other = dataclasses.replace(BASE, options=o._replace(**{field: _perturbed(getattr(o, field))}))
    assert other.key(META, 1) != BASE.key(META, 1), field


@pytest.mark.parametrize("change", [
    dict(stop_density=0.95), dict(n_particles=150), dict(gamma_s=0.905), dict(psi_deg=138.0), dict(eta=0.02),
    dict(T_ref_K=1660.0)])
def test_every_setting_changes_the_key(change):
    assert dataclasses.replace(BASE, **change).key(META, 1) != BASE.key(META, 1), change


def test_sample_and_seed_change_the_key_and_cache_dir_does_not():
    k = BASE.key(META, 1)
    assert BASE.key(META, 2) != k
    assert BASE.key(dict(META, initial_relative_density=0.60), 1) != k
    sd = dict(META["size_distribution"], sigma=0.35)
    assert BASE.key(dict(META, size_distribution=sd), 1) != k
    assert dataclasses.replace(BASE, cache_dir="/elsewhere").key(META, 1) == k
    # every realisation runs alone (tests/test_master_workers.py), so the process count is not a setting
    assert dataclasses.replace(BASE, workers=3).key(META, 1) == k


def test_hashed_sources_are_every_file_of_both_installed_packages():
    names = {n for n, _ in prod.source_files()}
    import fitting
    import jaxsinter

    for pkg_file, pkg in ((jaxsinter.__file__, "jaxsinter"), (fitting.__file__, "fitting")):
        root = pathlib.Path(pkg_file).resolve().parent
        expect = {f"{pkg}/{f.relative_to(root).as_posix()}" for f in root.rglob("*.py")}
        assert expect and expect <= names, sorted(expect - names)
    # not a hand-kept list: modules the old list left out are in
    assert {"jaxsinter/io/hdf5.py", "jaxsinter/core/schedule.py", "fitting/model.py", "fitting/production.py"} <= names


def test_library_versions_are_part_of_the_key(monkeypatch):
    k = BASE.key(META, 1)
    prod.source_hash.cache_clear()
    monkeypatch.setattr(prod.importlib.metadata, "version", lambda dist: "0.0.0-other")
    try:
        assert BASE.key(META, 1) != k
    finally:
        monkeypatch.undo()
        prod.source_hash.cache_clear()
    assert BASE.key(META, 1) == k


def test_key_does_not_depend_on_a_jaxsinter_folder_in_the_working_directory(tmp_path):
    """A folder named jaxsinter in the cwd (output of another tool) must not change the key."""
    decoy = tmp_path / "jaxsinter"
    decoy.mkdir()
    (decoy / "notes.py").write_text("# not the engine\n")
    (decoy / "results.txt").write_text("1 2 3\n")
    code = ("import json; from fitting import production as p; "
            f"print(p.EngineSettings(n_particles=100).key(json.loads({json.dumps(META)!r}), 1))")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    prod.source_hash.cache_clear()  # hash the files as they are now, not as an earlier test saw them
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == BASE.key(META, 1)


def _fake_curve(tag):
    lt = np.linspace(np.log(1e-34), np.log(1e-30), 50)
    rho = np.linspace(0.587, 0.9, 50)
    return mdl.MasterCurve(lt, rho, 0 * rho, 0 * rho, 0.587, dict(tag=tag))


class Simulated(Exception):
    """Raised by the stubbed engine: reaching it means the cache missed."""


def _no_engine(monkeypatch):
    """Any attempt to simulate raises Simulated (the cache was not used)."""
    import importlib

    def refuse(*a, **k):
        raise Simulated

    monkeypatch.setattr(prod, "packing_for_sample", lambda *a, **k: None)
    # the module (jaxsinter.run.simulate as an attribute may be the re-exported function)
    monkeypatch.setattr(importlib.import_module("jaxsinter.run.simulate"), "simulate_batch", refuse)


def _write(st, seed, curve, material=None):
    d = pathlib.Path(st.cache_dir)
    d.mkdir(parents=True, exist_ok=True)
    f = d / f"master_{st.key(META, seed)}.json"
    f.write_text(json.dumps(dict(curve.to_json(), key_material=material or st.key_material(META, seed))))


def test_a_cache_hit_across_step_options_is_impossible(tmp_path, monkeypatch):
    _no_engine(monkeypatch)
    without = dataclasses.replace(BASE, cache_dir=str(tmp_path), options=StepOptions(neck_bending=False))
    with_moments = dataclasses.replace(without, options=StepOptions(neck_bending=True))
    _write(without, 1, _fake_curve("without neck moments"))
    # served to the settings that made it
    assert prod.simulate_master_curves(META, [1], without, log=None)[0].info["tag"] == "without neck moments"
    # not to other step options: they simulate
    with pytest.raises(Simulated):
        prod.simulate_master_curves(META, [1], with_moments, log=None)
    # nor is a file whose stored key material differs from the settings (stale or colliding name)
    _write(with_moments, 1, _fake_curve("stale"), material=without.key_material(META, 1))
    with pytest.raises(Simulated):
        prod.simulate_master_curves(META, [1], with_moments, log=None)


def test_engine_settings_are_strict_json():
    # the report (RESULT.json) and the cache files must parse anywhere: no Infinity / NaN tokens
    import json

    from fitting.production import EngineSettings

    d = EngineSettings().to_json()
    assert d["options"]["dt_max_s"] is None  # the engine default is unbounded
    json.dumps(d, allow_nan=False)


def _two_fits_at_once(tmp_path, monkeypatch, fails=()):
    """Fits "a" (seeds 1, 2) and, 0.3 s later, "b" (seeds 2, 3) on one cache folder, in two threads
    (the lock is on the open lock file, so threads exclude each other as processes do). The stubbed
    engine takes 1 s and raises for a seed of ``fails`` when "a" simulates it. Returns the seeds each
    simulated and the curves each got (or the error)."""
    import threading
    import time

    from fitting import master_worker

    simulated = {"a": [], "b": []}

    def engine(meta, seeds, settings, workers, progress):
        who = threading.current_thread().name
        simulated[who].extend(seeds)
        time.sleep(1.0)
        if who == "a" and set(seeds) & set(fails):
            raise RuntimeError("a's engine failed")
        return [_fake_curve(f"seed {s} by {who}") for s in seeds]

    monkeypatch.setattr(master_worker, "run_realisations", engine)
    st = dataclasses.replace(BASE, cache_dir=str(tmp_path))
    got = {}

    def fit(seeds):
        try:
            got[threading.current_thread().name] = [c.info["tag"] for c in
                                                    prod.simulate_master_curves(META, seeds, st, log=None)]
        except RuntimeError as e:
            got[threading.current_thread().name] = str(e)

    a = threading.Thread(target=fit, args=([1, 2],), name="a")
    b = threading.Thread(target=fit, args=([2, 3],), name="b")
    a.start()
    time.sleep(0.3)
    b.start()
    a.join()
    b.join()
    return simulated, got


def test_an_entry_another_fit_is_computing_is_waited_for_not_computed_twice(tmp_path, monkeypatch):
    simulated, got = _two_fits_at_once(tmp_path, monkeypatch)
    assert simulated == {"a": [1, 2], "b": [3]}
    assert got == {"a": ["seed 1 by a", "seed 2 by a"], "b": ["seed 2 by a", "seed 3 by b"]}


def test_when_the_fit_computing_an_entry_fails_the_waiting_fit_computes_it(tmp_path, monkeypatch):
    simulated, got = _two_fits_at_once(tmp_path, monkeypatch, fails=(2,))
    assert got["a"] == "a's engine failed"
    assert simulated == {"a": [1, 2], "b": [3, 2]}
    assert got["b"] == ["seed 2 by b", "seed 3 by b"]
