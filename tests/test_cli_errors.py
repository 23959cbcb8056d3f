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


def test_simulate_without_config_is_one_line_and_status_2(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path / "r.h5")]) == 2
    assert "CONFIG.toml" in _one_error_line(capsys)
    assert main(["simulate", str(tmp_path / "absent.toml"), "--out", str(tmp_path / "r.h5")]) == 2
    assert "absent.toml" in _one_error_line(capsys)
    assert not (tmp_path / "r.h5").exists()


def _status_of_bad_arguments(entry, argv) -> int:
    try:
        return entry(argv)
    except SystemExit as e:  # argparse exits; the console script's status is e.code
        return e.code


def test_bad_arguments_of_every_command_are_one_line_and_status_2(tmp_path, capsys):
    from fitting.cli import main as fitting_main
    from jaxsinter.bench import main as bench_main

    cases = [(main, ["simulate"]), (main, ["frobnicate"]), (main, ["pack", "c.toml"]),
             (main, ["sweep", "c.toml"]), (main, ["sweep-plot", "a.h5"]), (main, ["tomo", "segment"]),
             (bench_main, ["engine", "--bogus"]), (fitting_main, ["calibrate"]), (fitting_main, ["predict", "c.toml"])]
    for entry, argv in cases:
        assert _status_of_bad_arguments(entry, argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: "), (argv, err)


def test_fitting_and_sweep_bad_files_are_one_line_and_status_2(tmp_path, capsys):
    from fitting.cli import main as fitting_main

    assert fitting_main(["calibrate", str(tmp_path / "absent.toml"), "--out", str(tmp_path / "r.json")]) == 2
    assert "absent.toml" in _one_error_line(capsys)
    (tmp_path / "bad.toml").write_text("[schedule]\nheating_rat = 5\n")
    assert main(["sweep", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "s.h5")]) == 2
    assert "heating_rat" in _one_error_line(capsys)
