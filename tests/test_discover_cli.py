"""`fitting discover CONFIG.toml --out REPORT.json --plot REPORT.png` end to end, and its bad input."""
import json
import pathlib
import shutil

import pytest

from fitting.cli import main

DATA = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic"


def _copy_case(tmp_path, case="temperature_lag"):
    d = tmp_path / f"hidden_{case}"
    shutil.copytree(DATA / f"hidden_{case}", d)
    (d / "truth.json").unlink()  # the workflow must not need it
    return d


@pytest.mark.slow
def test_cli_writes_report_and_figure(tmp_path, capsys):
    d = _copy_case(tmp_path)
    out, png = tmp_path / "r" / "REPORT.json", tmp_path / "r" / "REPORT.png"
    assert main(["discover", str(d / "discover.toml"), "--out", str(out), "--plot", str(png)]) == 0
    rep = json.loads(out.read_text())
    printed = capsys.readouterr().out
    assert "[1/4] base fit" in printed and "[4/4] gap" in printed  # progress while it runs
    assert rep["verdict"] == "missing effect named" and rep["named"] == ["temperature_lag"]
    for c in rep["candidates"]:
        assert {"name", "delta_bic", "held_out_rms", "parameters"} <= set(c)
        for p in c["parameters"].values():
            assert {"value", "unit"} <= set(p)
    fin = rep["final"]["parameters"]
    assert fin["tau"]["unit"] == "s" and fin["tau"]["se"] > 0
    assert rep["gap_after"]["rms"] < rep["gap_before"]["rms"] and "max" in rep["gap_after"]
    assert png.stat().st_size > 20000


def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    d = _copy_case(tmp_path)
    meta = json.loads((d / "sample.json").read_text())
    meta.pop("density_uncertainty")
    (d / "sample.json").write_text(json.dumps(meta))
    assert main(["discover", str(d / "discover.toml"), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "density_uncertainty" in err and len(err.splitlines()) == 1
    meta["density_uncertainty"] = 0.002
    (d / "sample.json").write_text(json.dumps(meta))
    cfg = (d / "discover.toml").read_text()
    # a stored master-curve file is no longer an input: an old config naming one fails loudly
    (d / "discover.toml").write_text(cfg.replace("[discover]", '[discover]\nmasters_file = "m.json"'))
    assert main(["discover", str(d / "discover.toml"), "--out", str(tmp_path / "x.json")]) == 2
    assert "masters_file" in capsys.readouterr().err
    (d / "discover.toml").write_text(cfg.replace("[discover]", "[discover]\nmargin_bik = 3"))
    assert main(["discover", str(d / "discover.toml"), "--out", str(tmp_path / "x.json")]) == 2
    assert "margin_bik" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
