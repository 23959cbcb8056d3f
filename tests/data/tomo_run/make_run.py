"""Regenerate tests/data/tomo_run/run.h5: a short free-sintering DEM run used by the tomography
closing-the-loop test and notebooks/tomography.ipynb (the run costs minutes; the test reads it).

Packing: tests/tomo_synth.relaxed_spheres(300, density 0.61, polydispersity 0.1, seed 7), mean
radius 10 µm, grown by 0.4 % for initial contacts, written to packing.csv (x,y,z,r in µm) and
sintered with `jaxsinter simulate run.toml --out run.h5` (Cu at 1100 degC, free cell, one frame
every 20-step chunk, stop at relative density 0.645).

    cd tests/data/tomo_run && ../../../.venv/bin/python make_run.py
"""
import csv
import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from tomo_synth import relaxed_spheres  # noqa: E402

R_UM = 10.0
TOML = """[packing]
csv = "packing.csv"
cell_um = [{L}, {L}, {L}]

[[materials]]
preset = "Cu"

[model]
T_ref_K = 1373.15
eta = 0.01

[schedule]
T_start_K = 1373.15
segments = [{{hold_s = 100000.0}}]

[cell]
mode = "free"

[stop]
density = 0.645

[numerics]
rotations = false
neck_bending = false
max_delta_fraction = 0.1
cg_tol = 1e-7
chunk_steps = 20
frame_every_chunks = 1
"""


def main():
    x, r, L = relaxed_spheres(300, 0.61, 0.1, 7, tol=0.004)
    with open(HERE / "packing.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "z", "r"])
        for (a, b, c), rr in zip(x * R_UM, r * R_UM * 1.004):
            w.writerow([f"{a:.9f}", f"{b:.9f}", f"{c:.9f}", f"{rr:.9f}"])
    (HERE / "run.toml").write_text(TOML.format(L=f"{L * R_UM:.9f}"))
    subprocess.run([sys.executable, "-m", "jaxsinter", "simulate", "run.toml", "--out", "run.h5", "--overwrite",
                    "--quiet"], cwd=HERE, check=True)


if __name__ == "__main__":
    main()
