"""hydroarc verify: compiles a C export and runs its closed loop against the JAX one (noisy
readings in both); passes on a true export, fails (exit 1) on one whose controller differs
from the record by a gain changed by 1e-3, refuses a folder that is not an export (exit 2);
the replay file says what it holds and the export's main.c replays it."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from hydroarc.cli import main
from hydroarc_jax import jsonfiles

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="no C compiler")


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    d = tmp_path_factory.mktemp("verify") / "ctrl"
    paper = str(jsonfiles.data_path("gains_arc_paper.json"))
    assert main(["export", paper, "--format", "c-controller", "--out", str(d), "--force"]) == 0
    return d


def test_defaults_agree():
    from hydroarc import verify_cmd
    from hydroarc_jax.c_controller import verify

    assert verify_cmd.DEFAULT_TOL_U_V == verify.TOL_U_V
    assert verify_cmd.DEFAULT_TOL_X_M == verify.TOL_X_M


def test_verify_passes_on_the_export_and_writes_the_replay(export, capsys, tmp_path):
    rec = json.loads((export / "export_record.json").read_text())
    assert rec["validated"] is False and rec["forced"] is True and rec["controller"] == "arc1"
    assert main(["verify", str(export), "--duration", "0.6", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("PASS: arc1 on fast-p2p, 600 samples")
    du = float(out.split("max |u_C - u_JAX| = ")[1].split(" V")[0])
    dx = float(out.split("max |x_C - x_JAX| = ")[1].split(" m")[0])
    assert du <= 1e-9 and dx <= 1e-12  # far inside the tolerances
    text = (export / "verify_replay.csv").read_text()
    assert "RAW READINGS the controller saw" in text and "\nt,x_des,x,v,p1,p2,u\n" in text
    rows = np.loadtxt(export / "verify_replay.csv", delimiter=",", comments="#", skiprows=5)
    assert rows.shape == (600, 7) and np.all(np.diff(rows[:, 0]) > 0)
    # the readings carry the noise: x differs from sample to sample at standstill
    assert np.std(np.diff(rows[:50, 2])) > 1e-4
    make = shutil.which("make")
    if make:  # the export's own replay example reads the file: the first 250 samples free
        head = tmp_path / "head.csv"
        head.write_text("".join(text.splitlines(True)[:5 + 250]))
        r = subprocess.run([make, "-s", "replay"], cwd=export, capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        r = subprocess.run([str(export / "replay"), str(head), "1e-9"], capture_output=True,
                           text=True)
        assert r.returncode == 0, r.stderr


def test_verify_fails_when_the_c_is_not_the_recorded_controller(export, capsys, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(export, bad)
    rec = json.loads((bad / "export_record.json").read_text())
    rec["gains"]["kp"] *= 1.001
    (bad / "export_record.json").write_text(json.dumps(rec))
    assert main(["verify", str(bad), "--duration", "0.6"]) == 1
    assert capsys.readouterr().out.startswith("FAIL")


def test_verify_refuses_a_folder_that_is_not_an_export(tmp_path, capsys):
    assert main(["verify", str(tmp_path)]) == 2
    assert "export_record.json" in capsys.readouterr().err
    assert main(["verify", str(tmp_path), "--tol-u", "-1"]) == 2
