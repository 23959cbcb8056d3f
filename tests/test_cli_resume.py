"""Command line: dp3D input run, plot, and a killed run resumed from its last frame."""
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from jaxsinter.io.hdf5 import read_run

from helpers import DP3D_CU400

CONFIG = f"""
[packing]
dp3d = "{DP3D_CU400 / 'p400p6365R6p75'}"
[[materials]]
preset = "Cu"
[model]
T_ref_K = 1373.15
[schedule]
T_start_K = 1373.15
segments = [{{hold_s = 10000.0}}]
[stop]
density = 0.75
[numerics]
rotations = false
chunk_steps = 40
frame_every_chunks = 1
"""


def _cli(*args):
    return [sys.executable, "-m", "jaxsinter", *args]


@pytest.mark.slow
def test_dp3d_input_and_plot(tmp_path):
    out = tmp_path / "cu400.h5"
    r = subprocess.run(_cli("simulate", "--dp3d", str(DP3D_CU400 / "input_dp3D"), "--until", "density>=0.66",
                            "--out", str(out), "--quiet"), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    run = read_run(out)
    assert run.observables["relative_density"][-1] >= 0.66
    assert run.config["options"]["rotations"] is False  # dp3D no_rotation
    r = subprocess.run(_cli("plot", str(out)), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and out.with_suffix(".png").stat().st_size > 10_000


def test_dp3d_input_without_termination_needs_until(tmp_path):
    r = subprocess.run(_cli("simulate", "--dp3d", str(DP3D_CU400 / "input_dp3D"), "--out", str(tmp_path / "x.h5")),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "termination" in r.stderr and "--until" in r.stderr


@pytest.mark.slow
def test_killed_run_resumes(tmp_path):
    cfg = tmp_path / "run.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "run.h5"
    p = subprocess.Popen(_cli("simulate", str(cfg), "--out", str(out), "--quiet"), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    deadline = time.time() + 300
    frames = 0
    while time.time() < deadline and p.poll() is None:
        time.sleep(1.0)
        try:
            with h5py.File(out, "r", locking=False) as f:
                frames = int(f["trajectory"].attrs.get("n_frames", 0))
        except (OSError, KeyError):
            continue
        if frames >= 2:
            break
    assert p.poll() is None, "run finished before it could be killed"
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    killed = read_run(out)
    assert len(killed.observables["time_s"]) > 0
    rho_killed = killed.observables["relative_density"][-1]
    assert rho_killed < 0.75
    r = subprocess.run(_cli("simulate", str(cfg), "--out", str(out), "--resume", "--quiet"), capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    done = read_run(out)
    t = done.observables["time_s"]
    assert np.all(np.diff(t) >= 0), "time must stay monotonic across the resume"
    assert done.observables["relative_density"][-1] >= 0.75
    # the rows computed before the kill are kept (up to the last frame)
    n_keep = int(killed.frame_observable_rows[-1])
    np.testing.assert_array_equal(done.observables["time_s"][:n_keep], killed.observables["time_s"][:n_keep])
