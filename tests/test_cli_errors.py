"""Every ``jaxsinter`` subcommand ends bad input with one line on stderr and exit status 2."""
from __future__ import annotations

from jaxsinter.cli.main import main


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    return err[0]


def test_pack_bad_value_is_one_line_and_status_2(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('kind = "crystal"\ndensity = 0.6\n')
    out = tmp_path / "pack.h5"
    assert main(["pack", str(cfg), "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "kind" in line and "crystal" in line
    assert not out.exists()


def test_pack_bad_toml_and_missing_file_are_status_2(tmp_path, capsys):
    cfg = tmp_path / "broken.toml"
    cfg.write_text("kind = \n")
    assert main(["pack", str(cfg), "--out", str(tmp_path / "p.h5")]) == 2
    assert "not valid TOML" in _one_error_line(capsys)
    assert main(["pack", str(tmp_path / "absent.toml"), "--out", str(tmp_path / "p.h5")]) == 2
    assert "absent.toml" in _one_error_line(capsys)
