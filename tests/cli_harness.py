"""Running the CLI in-process and checking the README's failure guarantees.

Used by ``tests/test_failures_*.py``, ``tests/test_fuzz_cli.py`` and ``benchmarks/fuzz_long.py``:

- the exit code is 0, 1 or 2 (argparse's usage errors are 2);
- no traceback reaches the user (one line for an unexpected error; tracebacks only with
  ``--debug``);
- on exit 2 nothing is written: the folder tree is byte-for-byte what it was;
- inputs are never modified, whatever the exit code.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
from pathlib import Path

from hydroarc.cli import main


def run_cli(argv) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ``hydroarc argv`` run in this process."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse: --help (0) and usage errors (2)
            rc = e.code if isinstance(e.code, int) else 2
    return rc, out.getvalue(), err.getvalue()


def tree(root) -> dict:
    """{relative path: sha256 or 'dir' or 'link -> target'} of everything under ``root``."""
    root = Path(root)
    out = {}
    if not root.exists():
        return out
    for dirpath, dirs, files in os.walk(root):
        for d in dirs:
            p = Path(dirpath) / d
            out[str(p.relative_to(root))] = ("link -> " + os.readlink(p)) if p.is_symlink() else "dir"
        for f in files:
            p = Path(dirpath) / f
            if p.is_symlink():
                out[str(p.relative_to(root))] = "link -> " + os.readlink(p)
            else:
                out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def check_guarantees(argv, root, inputs=(), allowed=(0, 1, 2)):
    """Run ``argv`` and assert the guarantees above; ``root`` holds every input and output of
    the run, ``inputs`` are the input paths. Returns (rc, stdout, stderr)."""
    before = tree(root)
    ins = {str(p): (Path(p).read_bytes() if Path(p).is_file() else None) for p in inputs}
    # Relative paths in argv land in ``root`` (never in the repository), and are checked too.
    cwd = os.getcwd()
    os.chdir(root)
    try:
        rc, out, err = run_cli(argv)
    finally:
        os.chdir(cwd)
    assert rc in allowed, f"exit code {rc} for {argv}:\n{err[-2000:]}"
    assert "Traceback" not in err and "Traceback" not in out, f"traceback for {argv}:\n{err[-3000:]}"
    if rc == 2:
        after = tree(root)
        assert after == before, (f"exit 2 wrote or removed files for {argv}: "
                                 f"{sorted(set(after.items()) ^ set(before.items()))[:10]}\n{err[-500:]}")
    for p, data in ins.items():
        if data is not None:
            assert Path(p).read_bytes() == data, f"input {p} changed by {argv}"
    return rc, out, err
