"""``jaxsinter tomo render|segment|track|analyse`` end to end on the stored DEM run, the measured
powder for ``jaxsinter pack``, and one-line errors with exit status 2."""
import json
import pathlib

import numpy as np
import pytest

from jaxsinter.cli.main import main

RUN = pathlib.Path(__file__).parent / "data" / "tomo_run" / "run.h5"


def test_render_segment_track_analyse(tmp_path, capsys):
    scans = []
    for k in (0, 8):
        stack = tmp_path / f"f{k}.tif"
        assert main(["tomo", "render", str(RUN), "--voxel-um", "1.25", "--frame", str(k), "--shape", "64,64,64",
                     "--seed", str(k), "--out", str(stack)]) == 0
        csv = tmp_path / f"f{k}.csv"
        labels = tmp_path / f"l{k}.h5"
        assert main(["tomo", "segment", str(stack), "--voxel-um", "1.25", "--out", str(csv),
                     "--labels", str(labels)]) == 0
        assert csv.is_file() and csv.with_suffix(".extra.csv").is_file() and labels.is_file()
        scans.append(str(csv))
    tracks = tmp_path / "tracks.csv"
    assert main(["tomo", "track", *scans, "--out", str(tracks)]) == 0
    rep = json.loads(tracks.with_suffix(".json").read_text())
    pair = rep["pairs"][0]
    assert pair["linked"] >= 0.95 * pair["n_from"]
    assert len(pair["lost"]) == pair["n_from"] - pair["linked"]  # every unlinked particle is reported
    out, fig = tmp_path / "report.json", tmp_path / "fig.png"
    assert main(["tomo", "analyse", str(tracks), "--out", str(out), "--plot", str(fig)]) == 0
    img = json.loads(out.read_text())
    run_out = tmp_path / "run_report.json"
    assert main(["tomo", "analyse", str(RUN), "--out", str(run_out), "--plot", str(tmp_path / "run.png")]) == 0
    dem = json.loads(run_out.read_text())
    assert fig.stat().st_size > 10_000 and (tmp_path / "run.png").is_file()
    # images and simulation, one metric: the same shrinkage between the first and last frame
    assert abs(img["eps_affine"][-1] - dem["eps_affine"][-1]) < 1e-3, (img["eps_affine"], dem["eps_affine"])
    assert sum(img["n_flagged"]) == 0 and sum(dem["n_flagged"]) == 0


def test_measured_powder_feeds_the_packer(tmp_path):
    from jaxsinter.cli.pack import build_from_config, distribution_from_table
    from jaxsinter.tomo.measure import measured_powder

    stack, csv = tmp_path / "s.h5", tmp_path / "p.csv"
    assert main(["tomo", "render", str(RUN), "--voxel-um", "1.25", "--shape", "80,80,80", "--out", str(stack)]) == 0
    assert main(["tomo", "segment", str(stack), "--voxel-um", "1.25", "--out", str(csv)]) == 0
    dist = distribution_from_table({"kind": "measured", "particles_csv": str(csv)}, "powder")
    _, rho, info = measured_powder(csv)
    r = dist.sample_radii_m(20000, np.random.default_rng(0)) * 1e6
    assert abs(r.mean() / 10.04 - 1) < 0.02  # the run's mean radius is 10.04 µm
    assert 0.6 < rho < 0.64 and info["n_interior"] > 30
    with pytest.raises(Exception, match="density"):
        build_from_config({"kind": "regular", "density": "measured", "n": 10,
                           "powder": {"kind": "lognormal", "median_um": 20.0, "sigma": 0.1}})


@pytest.mark.parametrize("argv, words", [
    (["tomo", "segment", "STACK", "--voxel-um", "-1", "--out", "x.csv"], "--voxel-um"),
    (["tomo", "segment", "missing.tif", "--voxel-um", "1", "--out", "x.csv"], "missing.tif"),
    (["tomo", "render", str(RUN), "--voxel-um", "0", "--out", "x.tif"], "--voxel-um"),
    (["tomo", "render", str(RUN), "--voxel-um", "1", "--frame", "99", "--out", "x.tif"], "frame"),
    (["tomo", "track", "only.csv", "--out", "t.csv"], "SCANS"),
    (["tomo", "analyse", "nothing.csv", "--out", "r.json"], "nothing.csv"),
    (["tomo", "bogus"], "invalid choice"),
])
def test_bad_input_is_one_line_and_exit_status_2(tmp_path, capsys, monkeypatch, argv, words):
    monkeypatch.chdir(tmp_path)
    import tifffile

    tifffile.imwrite(tmp_path / "STACK", np.zeros((8, 8), np.float32))
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and words in err, err


def test_flat_stack_and_unrelated_scans_are_errors(tmp_path, capsys):
    import tifffile

    tifffile.imwrite(tmp_path / "flat.tif", np.zeros((16, 16), np.float32))
    assert main(["tomo", "segment", str(tmp_path / "flat.tif"), "--voxel-um", "1", "--out",
                 str(tmp_path / "x.csv")]) == 2
    assert "3-D" in capsys.readouterr().err
    rng = np.random.default_rng(0)
    for name in ("a", "b"):
        pts = rng.random((60, 3)) * 100
        with open(tmp_path / f"{name}.csv", "w") as fh:
            fh.write("x,y,z,r\n" + "".join(f"{x},{y},{z},5\n" for x, y, z in pts))
    assert main(["tomo", "track", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "--out",
                 str(tmp_path / "t.csv")]) == 2
    assert "no overlap" in capsys.readouterr().err
