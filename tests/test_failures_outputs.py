"""Issue 12, output safety: output paths are checked before any work, inputs are never
destroyed, symbolic links are written through, output folders are locked, and every command
writes a manifest and removes its own stale files (README "Exit codes and failure guarantees").

The preflight tests replace each command's computation by a trap: reaching it fails the test,
so "before any work" is checked, not assumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

import hydroarc.pipeline as pipeline_mod
import hydroarc.synth_logs as synth_mod
import hydroarc_jax.compare as compare_mod
import hydroarc_jax.export as export_mod
import hydroarc_jax.simulate as simulate_mod
import identification
import tuning.tune as tune_mod
from cli_harness import check_guarantees, run_cli, tree
from hydroarc import outputs
from hydroarc_jax.errors import InputError
from hydroarc_jax.jsonfiles import data_path
from tuning import sweep as sweep_mod

GAINS = data_path("gains_arc_paper.json")
LOGS = data_path("logs")


@pytest.fixture
def no_work(monkeypatch):
    """Every command's computation raises: an output problem must be found before it.
    (Patched where each is defined: the commands import their computation when they run.)"""
    def trap(*a, **k):
        raise AssertionError("the computation started before the output path was checked")

    for mod, name in ((simulate_mod, "simulate"), (compare_mod, "run_comparison"),
                      (identification, "identify"), (export_mod, "export_gains"),
                      (export_mod, "load_for_export"), (tune_mod, "run_tuning"),
                      (synth_mod, "synth_logs"), (sweep_mod, "sweep_grid"),
                      (pipeline_mod, "run_pipeline")):
        monkeypatch.setattr(mod, name, trap)


def _commands(folder, file):
    """(argv) of every command writing into the output folder ``folder`` / the file ``file``."""
    return [
        ["simulate", "--duration", "0.02", "--out", folder],
        ["compare", "--duration", "0.02", "--out", folder],
        ["identify", LOGS, "--static-only", "--out", file],
        ["identify", LOGS, "--static-only", "--out", Path(tempfile.gettempdir()) / "x.json",
         "--report", folder],
        ["export", GAINS, "--force", "--format", "json", "--out", file],
        ["export", GAINS, "--force", "--format", "c-controller", "--out", folder],
        ["tune", "--out", folder],
        ["synth-logs", "--out", folder],
        ["sweep", "--grid", "kp=5:10:2", "--out", folder],
        ["pipeline", "--out", folder],
    ]


def _read_only_root():
    """A folder nothing can be written into, even by root (a read-only file system)."""
    for cand in ("/sys", "/proc"):
        if os.path.isdir(cand):
            try:
                fd, p = tempfile.mkstemp(dir=cand)
            except OSError:
                return Path(cand)
            os.close(fd)
            os.unlink(p)
    return None


def test_read_only_output_is_refused_before_any_work(tmp_path, no_work):
    ro = _read_only_root()
    if ro is None:
        pytest.skip("no read-only file system here")
    for argv in _commands(ro / "hydroarc-test-out", ro / "hydroarc-test.json"):
        rc, _, err = check_guarantees(argv, tmp_path)
        assert rc == 2 and "cannot be written" in err, (argv, err)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_is_refused(tmp_path, no_work):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        for argv in _commands(ro / "out", ro / "p.json"):
            rc, _, err = check_guarantees(argv, tmp_path)
            assert rc == 2 and "cannot be written" in err, (argv, err)
    finally:
        ro.chmod(0o755)


def test_output_under_a_regular_file_is_refused(tmp_path, no_work):
    f = tmp_path / "file.txt"
    f.write_text("not a folder")
    for argv in _commands(f / "sub", f / "p.json"):
        rc, _, err = check_guarantees(argv, tmp_path, inputs=[f])
        assert rc == 2 and "regular file" in err and str(f) in err, (argv, err)


def test_output_folder_that_is_an_existing_file_is_refused(tmp_path, no_work):
    f = tmp_path / "file.txt"
    f.write_text("a file")
    folder_cmds = [a for a in _commands(f, tmp_path / "unused.json") if "--out" in a
                   and a[a.index("--out") + 1] == f or "--report" in a]
    assert len(folder_cmds) == 8
    for argv in folder_cmds:
        rc, _, err = check_guarantees(argv, tmp_path, inputs=[f])
        assert rc == 2 and "not a folder" in err, (argv, err)


def test_output_file_that_is_a_folder_is_refused(tmp_path, no_work):
    for argv in (["identify", LOGS, "--static-only", "--out", tmp_path],
                 ["export", GAINS, "--force", "--format", "json", "--out", tmp_path]):
        rc, _, err = check_guarantees(argv, tmp_path)
        assert rc == 2 and "is a folder" in err


# -- inputs are never destroyed ------------------------------------------------------------------

def test_export_refuses_to_overwrite_its_input(tmp_path, no_work):
    g = tmp_path / "G.json"
    g.write_bytes(GAINS.read_bytes())
    link = tmp_path / "link.json"
    link.symlink_to(g.name)
    params = tmp_path / "P.json"
    params.write_bytes(data_path("plant_params.json").read_bytes())
    for out in (g, link, params):
        rc, _, err = check_guarantees(["export", g, "--force", "--format", "json", "--params",
                                       params, "--out", out], tmp_path, inputs=[g, params])
        assert rc == 2 and "is also an input" in err, err
    assert link.is_symlink()


def test_tune_and_identify_refuse_outputs_that_are_their_inputs(tmp_path, no_work):
    out = tmp_path / "run"
    out.mkdir()
    init = out / "gains.json"  # tune writes DIR/gains.json
    init.write_bytes(GAINS.read_bytes())
    rc, _, err = check_guarantees(["tune", "--init", init, "--out", out], tmp_path, inputs=[init])
    assert rc == 2 and "is also an input" in err
    logs = tmp_path / "logs"
    logs.mkdir()
    log = logs / "ext_v010p00mmps.csv"
    log.write_bytes((LOGS / log.name).read_bytes())
    rc, _, err = check_guarantees(["identify", logs, "--out", log], tmp_path, inputs=[log])
    assert rc == 2 and "destroy that log" in err


def test_symlinked_output_is_written_through(tmp_path):
    target = tmp_path / "real.h"
    target.write_text("old\n")
    link = tmp_path / "gains.h"
    link.symlink_to(target.name)
    rc, _, err = check_guarantees(["export", GAINS, "--force", "--out", link], tmp_path,
                                  inputs=[GAINS])
    assert rc == 0, err
    assert link.is_symlink() and os.readlink(link) == target.name  # the link is kept
    assert "HYDROARC_KP" in target.read_text()  # its target got the export
    dangling = tmp_path / "d.h"
    dangling.symlink_to("nowhere/x.h")
    rc, _, err = check_guarantees(["export", GAINS, "--force", "--out", dangling], tmp_path)
    assert rc == 2 and "does not exist" in err


# -- locks ---------------------------------------------------------------------------------------

HOLD = ("import sys, time; from hydroarc.outputs import FolderLock; "
        "FolderLock(sys.argv[1], 'hydroarc tune', name=sys.argv[2]).acquire(); "
        "print('held', flush=True); time.sleep(120)")


@pytest.fixture
def holder(tmp_path):
    """Start another process that holds a lock; yields a function (folder, lock name) -> pid."""
    procs = []

    def start(folder, name=outputs.LOCK_NAME):
        Path(folder).mkdir(parents=True, exist_ok=True)
        p = subprocess.Popen([sys.executable, "-c", HOLD, str(folder), name],
                             stdout=subprocess.PIPE, text=True,
                             cwd=Path(__file__).resolve().parents[1])
        assert p.stdout.readline().strip() == "held"
        procs.append(p)
        return p.pid

    yield start
    for p in procs:
        p.kill()
        p.wait()


def test_a_second_run_on_a_locked_folder_exits_2_naming_the_holder(tmp_path, holder, no_work):
    out = tmp_path / "busy"
    pid = holder(out)
    host = __import__("socket").gethostname()
    for argv in (["tune", "--out", out], ["sweep", "--grid", "kp=5:10:2", "--out", out],
                 ["pipeline", "--out", out],
                 ["identify", LOGS, "--static-only", "--out", tmp_path / "p.json", "--report",
                  out]):
        rc, _, err = check_guarantees(argv, tmp_path)
        assert rc == 2 and f"pid {pid} on {host}" in err and "started" in err, (argv, err)
    pid2 = holder(tmp_path, ".p.json.hydroarc.lock")  # identify --out FILE locks that file
    rc, _, err = check_guarantees(["identify", LOGS, "--static-only", "--out", tmp_path / "p.json"],
                                  tmp_path)
    assert rc == 2 and f"pid {pid2}" in err


def test_the_lock_of_a_dead_run_is_taken_over(tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (out / outputs.LOCK_NAME).write_text(json.dumps(
        {"command": "hydroarc tune", "pid": dead.pid, "host": "h", "started": "then"}))

    def stub(*a, **k):
        from tuning.tune import TuningError

        assert (out / outputs.LOCK_NAME).exists()  # held while the run works
        raise TuningError("stopped by the test")

    monkeypatch.setattr(tune_mod, "run_tuning", stub)  # tune_cmd imports it when it runs
    rc, _, err = run_cli(["tune", "--out", out])
    assert rc == 1 and f"taking over the lock of hydroarc tune (pid {dead.pid}" in err
    assert not (out / outputs.LOCK_NAME).exists()  # released at the end


def test_lock_is_exclusive_within_one_process_too(tmp_path):
    first = outputs.FolderLock(tmp_path, "a").acquire()
    with pytest.raises(InputError, match=f"pid {os.getpid()}"):
        outputs.FolderLock(tmp_path, "b").acquire()
    first.release()
    outputs.FolderLock(tmp_path, "b").acquire().release()
    assert not (tmp_path / outputs.LOCK_NAME).exists()


# -- manifests and stale files -------------------------------------------------------------------

def _finish_claim(folder, write, rc=0, crashed=False, **kw):
    c = outputs.claim("hydroarc test", folder, **kw)
    for name, text in write.items():
        p = Path(folder) / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return outputs.finish(rc, crashed)


def test_manifest_lists_the_files_and_a_rerun_removes_its_own_stale_ones(tmp_path):
    out = tmp_path / "o"
    _finish_claim(out, {"a.csv": "1", "heatmap_kp_k2s.png": "x", "sub/b.txt": "2"})
    doc = json.loads((out / outputs.MANIFEST_NAME).read_text())
    entry = doc["runs"]["hydroarc test"]
    assert sorted(f["path"] for f in entry["files"]) == ["a.csv", "heatmap_kp_k2s.png", "sub/b.txt"]
    assert entry["complete"] and entry["exit_code"] == 0
    (out / "heatmap_old.png").write_text("from a run before manifests")
    (out / "mine.txt").write_text("the user's file")
    removed = _finish_claim(out, {"a.csv": "3", "heatmap_kp_k3s.png": "y"})
    assert sorted(Path(p).name for p in removed) == ["b.txt", "heatmap_kp_k2s.png"]
    # files the manifest does not list are not this command's, whatever their names
    assert sorted(p.name for p in out.rglob("*") if p.is_file()) == [
        "a.csv", "heatmap_kp_k3s.png", "heatmap_old.png", outputs.MANIFEST_NAME, "mine.txt"]


def test_stale_cleanup_spares_inputs_and_crashes(tmp_path):
    out = tmp_path / "o"
    _finish_claim(out, {"gains.json": "g", "x.png": "p"})
    inp = out / "gains.json"
    _finish_claim(out, {"x.png": "q"}, inputs=(inp,))
    assert inp.exists()  # listed by the earlier run, but an input of this one
    _finish_claim(out, {"new.txt": "n"}, rc=1, crashed=True)
    assert (out / "x.png").exists()  # a crashed run removes nothing
    entry = json.loads((out / outputs.MANIFEST_NAME).read_text())["runs"]["hydroarc test"]
    assert not entry["complete"] and "x.png" in entry["stale_kept"]


def test_exit_2_after_the_claim_leaves_nothing(tmp_path):
    out = tmp_path / "a" / "b"
    before = tree(tmp_path)
    _finish_claim(out, {"half.txt": "written before the error"}, rc=2)
    assert tree(tmp_path) == before


def test_identify_report_rerun_removes_figures_of_dropped_logs(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    for src in sorted(LOGS.glob("*.csv"))[:6]:
        (logs / src.name).write_bytes(src.read_bytes())
    rep = tmp_path / "report"
    rc, _, err = check_guarantees(["identify", logs, "--static-only", "--quiet", "--out",
                                   tmp_path / "p.json", "--report", rep], tmp_path)
    assert rc in (0, 1), err
    first = {p.name for p in rep.glob("fit_*.png")}
    assert len(first) == 6 and (rep / outputs.MANIFEST_NAME).is_file()
    keep = sorted(logs.glob("*.csv"))[::2]
    mine = rep / "fit_my_overview.png"  # the user's figure, named like the report's
    mine.write_bytes(b"the user's own figure")
    rc, _, err = check_guarantees(["identify", *keep, "--static-only", "--quiet", "--out",
                                   tmp_path / "p.json", "--report", rep], tmp_path)
    assert rc in (0, 1), err
    second = {p.name for p in rep.glob("fit_*.png")} - {mine.name}
    assert second and second < first and "removed stale" in err
    assert mine.read_bytes() == b"the user's own figure" and mine.name not in err


def test_a_crash_before_any_file_leaves_no_new_folder(tmp_path):
    out = tmp_path / "new" / "run"
    _finish_claim(out, {}, rc=1, crashed=True)
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("sig, rc, word", [(signal.SIGTERM, 143, "terminated (SIGTERM)"),
                                           (signal.SIGINT, 130, "interrupted")])
def test_sigterm_during_tune_is_handled_like_ctrl_c(tmp_path, monkeypatch, capsys, sig, rc,
                                                    word):
    """A tuning stopped by SIGTERM (or Ctrl-C) says so, keeps its checkpoint for --resume,
    marks the manifest interrupted and releases the folder lock."""
    from hydroarc.cli import main

    out = tmp_path / "run"

    def stopped(*a, **k):
        (out / "checkpoint.json").write_text("{}")  # what the search saved so far
        os.kill(os.getpid(), sig)
        time.sleep(5)  # the handler raises before this returns
        raise AssertionError("the signal was not handled")

    monkeypatch.setattr(tune_mod, "run_tuning", stopped)
    assert main(["tune", "--quiet", "--out", str(out)]) == rc
    err = capsys.readouterr().err
    assert word in err and "--resume" in err and "unexpected" not in err
    assert (out / "checkpoint.json").is_file() and not (out / outputs.LOCK_NAME).exists()
    entry = json.loads((out / outputs.MANIFEST_NAME).read_text())["runs"]["hydroarc tune"]
    assert entry["complete"] is False and entry["exit_code"] == rc
    assert entry["interrupted"] == signal.Signals(sig).name
    assert signal.getsignal(signal.SIGTERM) is not None  # the handler was put back
