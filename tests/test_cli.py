"""The command line: bad input is refused up front with a one-line message and exit status 2."""

from __future__ import annotations

import json
import os

import pytest

from tiltdem.cli import main


@pytest.mark.parametrize("args,parameter,allowed", [
    (["--theta", "95"], "theta", "(0, 90) deg"),
    (["--theta", "0"], "theta", "(0, 90) deg"),
    (["--scale", "0"], "scale", "[1, 50]"),
    (["--mu", "-0.1"], "mu", "[0, 10]"),
    (["--fence-height", "0"], "fence_height", "(0, 1] d"),
    (["--kn", "0"], "kn", "(0, 1e+09] N/m"),
    (["--kn", "-5"], "kn", "(0, 1e+09] N/m"),
    (["--dt", "1e-3"], "dt", "<= 0.000182 s"),
    (["--interval", "0"], "interval", "(0, 10000] s"),
])
@pytest.mark.unit
def test_bad_values_are_refused(args, parameter, allowed, capsys, tmp_path):
    code = main(["run", *args, "--out", str(tmp_path / "r"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1
    assert err.startswith(f"tiltdem: error: {parameter}:")
    assert allowed in err
    assert not (tmp_path / "r" / "summary.json").exists()  # no work started


@pytest.mark.unit
def test_non_numbers_are_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--theta", "abc"])
    assert exc.value.code == 2
    assert "theta must be a number" in capsys.readouterr().err


@pytest.mark.unit
def test_unwritable_output_is_refused(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(["run", "--out", str(blocker / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "out: cannot write to" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere")
@pytest.mark.unit
def test_read_only_folder_is_refused(capsys, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    assert main(["run", "--out", str(ro / "run"), "--quiet"]) == 2


def test_toml_config_and_flags(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text("[run]\nscale = 1\ntheta = 25.0\nsettle_time = 0.1\nshake_time = 0.1\nrest_time = 0.1\n"
                   "interval = 0.2\nmax_extractions = 2\n")
    out = tmp_path / "r"
    assert main(["run", str(cfg), "--seed", "5", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["theta"] == 25.0 and summary["seed"] == 5 and summary["n_extractions"] == 2
    assert "regime =" in capsys.readouterr().out


@pytest.mark.unit
def test_toml_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("theta = 120\n")
    assert main(["run", str(bad), "--quiet"]) == 2
    assert "theta: got 120" in capsys.readouterr().err
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("tilt = 20\n")
    assert main(["run", str(unknown), "--quiet"]) == 2
    assert "tilt: unknown parameter" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "missing.toml"), "--quiet"]) == 2


@pytest.mark.unit
def test_parameters_page_is_in_sync():
    from pathlib import Path

    from tiltdem.config import parameters_markdown

    page = Path(__file__).parents[1] / "docs" / "parameters.md"
    assert parameters_markdown() in page.read_text(), "regenerate docs/parameters.md"


@pytest.mark.unit
def test_run_help_groups_the_flags_by_section(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    heads = [text.index(f"[{s}]: ") for s in ("physics", "protocol", "numerics", "output")]
    assert heads == sorted(heads)
    flags = {"--theta": 0, "--kn": 0, "--seed": 1, "--interval": 1, "--extraction-order": 1, "--dt": 2, "--threads": 3,
             "--energy-balance": 3}
    for flag, k in flags.items():
        at = text.index(f"  {flag} ")
        assert heads[k] < at and (k == 3 or at < heads[k + 1]), flag
    assert "does not change the results" in text[text.index("  --threads "):]


def test_ctrl_c_keeps_what_was_done(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "r"
    # 10 deg: no avalanche, so the run (90 extractions, 3 s each) is still going when interrupted
    proc = subprocess.Popen([sys.executable, "-m", "tiltdem.cli", "run", "--theta", "10", "--out", str(out),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline:  # wait for the first extraction rows
        csv_file = out / "extractions.csv"
        if csv_file.exists() and len(csv_file.read_text().splitlines()) >= 3:
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "interrupted" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    rows = (out / "extractions.csv").read_text().splitlines()
    assert len(rows) >= 3
    import h5py
    with h5py.File(out / "run.h5") as h5:  # readable, with the same rows
        assert len(h5["extractions/n"]) == len(rows) - 1


def test_blow_up_exits_1_with_a_diagnostic(tmp_path, capsys):
    cfg = tmp_path / "fragile.toml"
    # vmax far below the settling speeds: the first sphere that moves faster stops the run
    cfg.write_text("vmax = 1e-4\nextraction_speed = 5e-5\nshake_velocity = 5e-5\nsettle_time = 0.2\n")
    out = tmp_path / "r"
    assert main(["run", str(cfg), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "numerical instability at step" in err and "sphere" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"


@pytest.mark.unit
def test_speeds_must_stay_below_vmax(capsys, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("vmax = 0.3\n")
    assert main(["run", str(cfg), "--quiet"]) == 2
    assert "extraction_speed = 0.5 m/s must be below vmax" in capsys.readouterr().err


@pytest.mark.unit
def test_a_reader_that_leaves_early_gets_no_traceback():
    """``tiltdem sweep F --dry-run | head -1``: the listing meets a closed pipe; the command stops with
    the shell's 141 (128 + SIGPIPE) and nothing on stderr (it printed a BrokenPipeError traceback)."""
    import subprocess
    import sys
    from pathlib import Path

    sweep = Path(__file__).resolve().parents[1] / "sweeps" / "fig2b.toml"
    proc = subprocess.Popen([sys.executable, "-m", "tiltdem", "sweep", str(sweep), "--dry-run"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141 and err == "", err


@pytest.mark.unit
def test_a_broken_pipe_that_is_not_stdout_is_an_error(monkeypatch):
    """Only a closed stdout is quiet: a BrokenPipeError from another pipe (a socket, a FIFO) is raised."""
    def broken(args):
        raise BrokenPipeError("a socket")

    monkeypatch.setattr("tiltdem.cli.sweeps.cmd_catalog", broken)
    with pytest.raises(BrokenPipeError):
        main(["catalog", "anywhere"])
