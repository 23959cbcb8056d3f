"""Run files: incremental writes, survival of a SIGKILL, resume."""
import os
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from jaxsinter.errors import InputError
from jaxsinter.io.hdf5 import VARIABLE, RunWriter, last_checkpoint, read_run
from jaxsinter.core.params import COPPER, params_from_materials
from jaxsinter.core.particles import Packing

N = 4
UNITS = {"time_s": "s", "density": "1"}
SPEC = {"fractional_positions": ((N, 3), np.float64), "cell_m": ((3, 3), np.float64),
        "time_s": ((), np.float64), "ever_contact_keys": (VARIABLE, np.int64)}


def make_packing() -> Packing:
    pos = np.array([[1.0, 1.0, 1.0], [3.0, 1.0, 1.0], [1.0, 3.0, 1.0], [3.0, 3.0, 3.0]]) * 1e-6
    return Packing(positions_m=pos, radii_m=np.full(N, 1.0e-6), cell_m=np.diag([4e-6] * 3),
                   materials=np.zeros(N, int), material_names=("Cu",))


def make_params(T_ref=1373.15):
    return params_from_materials([COPPER], T_ref_K=T_ref)


CONFIG = {"dt_cap": 0.03, "schedule": {"T_K": [1373.15, 1373.15], "t_s": [0, 3600]}, "name": "cu4"}


def writer(path, resume=False, config=CONFIG, params=None, overwrite=False):
    return RunWriter(path, packing=make_packing(), params=params or make_params(), config=config,
                     observable_units=UNITS, checkpoint_spec=SPEC, resume=resume, overwrite=overwrite)


def rows(t0, n):
    t = t0 + np.arange(n, dtype=float)
    return {"time_s": t, "density": 0.6 + 1e-3 * t}


def state(k):
    return {"fractional_positions": np.full((N, 3), 0.1 * k), "cell_m": np.eye(3) * (4e-6 - 1e-8 * k),
            "time_s": np.float64(10.0 * k), "ever_contact_keys": np.arange(k + 1, dtype=np.int64)}


def frame(w, k):
    w.append_frame(10.0 * k, make_packing().positions_m * (1 - 1e-3 * k), np.eye(3) * (4e-6 - 1e-8 * k), state(k))


def test_write_and_read(tmp_path):
    path = tmp_path / "run.h5"
    with writer(path) as w:
        assert w.last_checkpoint() is None
        w.append_observables(rows(0, 5))
        frame(w, 0)
        w.append_observables(rows(5, 3))
        frame(w, 1)
    run = read_run(path)
    np.testing.assert_array_equal(run.observables["time_s"], np.arange(8.0))
    np.testing.assert_allclose(run.observables["density"], 0.6 + 1e-3 * np.arange(8.0))
    assert run.units == UNITS
    np.testing.assert_array_equal(run.times_s, [0.0, 10.0])
    assert run.positions_m.shape == (2, N, 3) and run.cells_m.shape == (2, 3, 3)
    np.testing.assert_array_equal(run.frame_observable_rows, [5, 8])
    np.testing.assert_array_equal(run.packing.radii_m, make_packing().radii_m)
    assert run.config == CONFIG
    p = make_params()
    np.testing.assert_array_equal(run.params.pair.log_delta_ref, np.asarray(p.pair.log_delta_ref))
    assert float(run.params.T_ref) == 1373.15
    ck = last_checkpoint(path)
    np.testing.assert_array_equal(ck["ever_contact_keys"], [0, 1])
    np.testing.assert_array_equal(ck["fractional_positions"], state(1)["fractional_positions"])
    assert float(ck["time_s"]) == 10.0
    with h5py.File(path, "r") as f:
        assert f["parameters/gamma_s"].attrs["unit"] == "J/m^2"
        assert f["parameters/log_delta_ref"].attrs["unit"] == "ln(m^6 J^-1 s^-1)"
        assert f["parameters/Q_b"].attrs["unit"] == "J/mol"
        assert f["parameters/psi"].attrs["unit"] == "rad"
        assert f["parameters/T_ref"].attrs["unit"] == "K"
        assert f["observables/density"].attrs["unit"] == "1"
        assert f["observables/time_s"].chunks is not None and f["observables/time_s"].maxshape == (None,)
        # two slots and the lengths: no dataset per frame
        assert sorted(f["checkpoint/ever_contact_keys"]) == ["length", "slot_0", "slot_1"]
        np.testing.assert_array_equal(f["trajectory/radii_m"][...], make_packing().radii_m)


def test_bad_appends(tmp_path):
    with writer(tmp_path / "run.h5") as w:
        with pytest.raises(InputError, match="declared names"):
            w.append_observables({"time_s": np.zeros(2)})
        with pytest.raises(InputError, match="declared names"):
            w.append_observables({**rows(0, 2), "pressure": np.zeros(2)})
        with pytest.raises(InputError, match="equal length"):
            w.append_observables({"time_s": np.zeros(2), "density": np.zeros(3)})
        with pytest.raises(InputError, match="positions_m"):
            w.append_frame(0.0, np.zeros((N + 1, 3)), np.eye(3), state(0))
        with pytest.raises(InputError, match="fractional_positions"):
            w.append_frame(0.0, np.zeros((N, 3)), np.eye(3), {**state(0), "fractional_positions": np.zeros(3)})
        frame(w, 1)
        with pytest.raises(InputError, match="time_s"):
            frame(w, 1)
        assert w.n_rows == 0 and w.n_frames == 1


def test_existing_file_needs_resume_or_overwrite(tmp_path):
    path = tmp_path / "run.h5"
    writer(path).close()
    with pytest.raises(InputError, match="resume=True"):
        writer(path)
    writer(path, overwrite=True).close()


WRITER_SCRIPT = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    import numpy as np
    import test_io_hdf5 as t
    w = t.writer({path!r})
    for k in range(3):
        w.append_observables(t.rows(4 * k, 4))
        t.frame(w, k)
    w.append_observables(t.rows(12, 2))   # rows after the last frame
    print("ready", flush=True)
    if {busy!r}:
        k = 3
        while True:                        # keep appending until killed
            w.append_observables(t.rows(2 + 4 * k, 4))
            t.frame(w, k)
            k += 1
    time.sleep(120)
""")


def run_and_kill(tmp_path, busy: bool, extra_s: float = 0.0):
    path = tmp_path / "killed.h5"
    script = WRITER_SCRIPT.format(tests=os.path.dirname(__file__), path=str(path), busy=busy)
    env = {**os.environ, "JAX_ENABLE_X64": "1", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready", proc.stderr.read()
        time.sleep(extra_s)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    return path


def test_killed_run_keeps_its_rows(tmp_path):
    path = run_and_kill(tmp_path, busy=False)
    run = read_run(path)
    np.testing.assert_array_equal(run.observables["time_s"], np.arange(14.0))
    np.testing.assert_array_equal(run.times_s, [0.0, 10.0, 20.0])
    np.testing.assert_array_equal(last_checkpoint(path)["ever_contact_keys"], [0, 1, 2])


def test_killed_while_writing_is_consistent(tmp_path):
    path = run_and_kill(tmp_path, busy=True, extra_s=0.5)
    run = read_run(path)
    frames = run.times_s.size
    assert frames >= 3
    np.testing.assert_array_equal(run.times_s, 10.0 * np.arange(frames))
    assert run.frame_observable_rows[-1] <= run.observables["time_s"].size
    ck = last_checkpoint(path)
    np.testing.assert_array_equal(ck["ever_contact_keys"], np.arange(frames))
    # and it resumes
    with writer(path, resume=True) as w:
        assert w.n_frames == frames
        assert w.n_rows == run.frame_observable_rows[-1]


def test_resume_truncates_and_continues(tmp_path):
    path = run_and_kill(tmp_path, busy=False)
    with writer(path, resume=True) as w:
        # 14 rows were written, but only 12 existed when the last frame (k = 2) was saved
        assert w.n_rows == 12 and w.n_frames == 3
        ck = w.last_checkpoint()
        assert float(ck["time_s"]) == 20.0
        np.testing.assert_array_equal(ck["fractional_positions"], state(2)["fractional_positions"])
        w.append_observables(rows(12, 4))
        frame(w, 3)
    run = read_run(path)
    np.testing.assert_array_equal(run.observables["time_s"], np.arange(16.0))
    np.testing.assert_array_equal(run.times_s, [0.0, 10.0, 20.0, 30.0])
    np.testing.assert_array_equal(last_checkpoint(path)["ever_contact_keys"], [0, 1, 2, 3])
    with h5py.File(path, "r") as f:
        assert sorted(f["checkpoint/ever_contact_keys"]) == ["length", "slot_0", "slot_1"]
        np.testing.assert_array_equal(f["checkpoint/ever_contact_keys/length"][...], [1, 2, 3, 4])


def test_resume_of_missing_file_starts_fresh(tmp_path):
    with writer(tmp_path / "new.h5", resume=True) as w:
        assert w.last_checkpoint() is None and w.n_rows == 0


def test_resume_rejects_other_run(tmp_path):
    path = tmp_path / "run.h5"
    with writer(path) as w:
        frame(w, 0)
    with pytest.raises(InputError, match=r"config\['dt_cap'\]"):
        writer(path, resume=True, config={**CONFIG, "dt_cap": 0.05})
    with pytest.raises(InputError, match=r"config\['schedule'\]\['T_K'\]"):
        writer(path, resume=True, config={**CONFIG, "schedule": {"T_K": [1300.0, 1300.0], "t_s": [0, 3600]}})
    with pytest.raises(InputError, match=r"parameters\.T_ref"):
        writer(path, resume=True, params=make_params()._replace(T_ref=np.float64(1300.0)))
    with pytest.raises(InputError, match=r"parameters\.log_delta_ref"):
        writer(path, resume=True, params=make_params(T_ref=1300.0))
    with pytest.raises(InputError, match=r"packing\.radii_m"):
        RunWriter(path, packing=Packing(positions_m=make_packing().positions_m, radii_m=np.full(N, 0.9e-6),
                                        cell_m=np.diag([4e-6] * 3), materials=np.zeros(N, int)),
                  params=make_params(), config=CONFIG, observable_units=UNITS, checkpoint_spec=SPEC, resume=True)
    with pytest.raises(InputError, match="observable_units"):
        RunWriter(path, packing=make_packing(), params=make_params(), config=CONFIG,
                  observable_units={**UNITS, "pressure": "Pa"}, checkpoint_spec=SPEC, resume=True)
    # the file is untouched by the failed attempts
    assert read_run(path).times_s.tolist() == [0.0]


def test_config_must_be_json(tmp_path):
    with pytest.raises(InputError, match="config"):
        writer(tmp_path / "run.h5", config={"f": object()})


def test_the_variable_entry_of_each_frame_reads_back_as_it_grows_and_shrinks(tmp_path):
    path = tmp_path / "run.h5"
    with writer(path) as w:
        for k, keys in enumerate(([3, 1, 4, 1, 5], [9, 2], [6, 5, 3, 5, 8, 9, 7], [], [3])):
            w.append_frame(10.0 * k, make_packing().positions_m, np.eye(3) * 4e-6,
                           dict(state(k), ever_contact_keys=np.array(keys, np.int64)))
            np.testing.assert_array_equal(w.last_checkpoint()["ever_contact_keys"], keys)
    np.testing.assert_array_equal(last_checkpoint(path)["ever_contact_keys"], [3])


def test_a_file_with_one_dataset_per_frame_is_read_and_resumed(tmp_path):
    """Run files of earlier versions kept the variable-length entry as one dataset named by its frame."""
    path = tmp_path / "old.h5"
    with writer(path) as w:
        for k in range(3):
            w.append_observables(rows(4 * k, 4))
            frame(w, k)
    with h5py.File(path, "a") as f:  # rewritten in the earlier layout
        g = f["checkpoint/ever_contact_keys"]
        for key in list(g):
            del g[key]
        g.create_dataset("2", data=state(2)["ever_contact_keys"])
    np.testing.assert_array_equal(last_checkpoint(path)["ever_contact_keys"], [0, 1, 2])
    with writer(path, resume=True) as w:
        assert w.n_frames == 3
        np.testing.assert_array_equal(w.last_checkpoint()["ever_contact_keys"], [0, 1, 2])
        frame(w, 3)
    np.testing.assert_array_equal(last_checkpoint(path)["ever_contact_keys"], [0, 1, 2, 3])
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["checkpoint/ever_contact_keys/length"][...], [-1, -1, 3, 4])
