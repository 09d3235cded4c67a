"""Output safety of the CLI: preflight, locks and manifests.

Every command checks each output path *before* any computation (:func:`check_file`,
:func:`check_folder`): the path can be written (its folder exists or can be created, and a
probe file can be created there), it is not under a regular file, it is not a folder where a
file is expected (or the reverse), and it is not one of the command's inputs (``hydroarc export
G.json --out G.json`` would have replaced the gains file). Symbolic links are written through
(:func:`hydroarc_jax.jsonfiles.write_atomic`): the target gets the new content, the link stays.
Every problem is an :class:`InputError`: exit code 2, nothing written.

:func:`claim` then takes the output folder for the run: it locks the folder (tune, pipeline,
sweep, identify: a second run on the same folder exits 2 naming the holder's pid, host and start
time; the lock of a dead process is taken over), and remembers what the folder held. When the
command ends, :func:`finish` (called by :func:`hydroarc.cli.main`) writes the folder's
manifest, ``hydroarc-manifest.json``, listing the files this run wrote (size, sha256), and
removes this command's stale files: files an earlier run of the same command listed in the
manifest and this run did not write again. The manifest is the only list of what a rerun may
remove: a file it does not list (the user's ``fit_my_overview.png`` beside the figures) is
never deleted, whatever its name. A run that exits 2 leaves nothing: files it created and the folder, if it
created it, are removed again. A run that crashes keeps the earlier files and records itself as
incomplete.
"""

from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import socket
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from hydroarc_jax import jsonfiles
from hydroarc_jax.errors import InputError

LOCK_NAME = ".hydroarc.lock"
MANIFEST_NAME = "hydroarc-manifest.json"
MANIFEST_FORMAT = "hydroarc.manifest"
#: Folders with more entries than this are not snapshotted (no manifest, no stale cleanup):
#: an output folder of this package holds a few dozen files.
MAX_SNAPSHOT_ENTRIES = 20_000
_PROBE_PREFIX = ".hydroarc-probe-"


# -- preflight --------------------------------------------------------------------------------

def _as_path(path, flag) -> Path:
    text = os.fspath(path) if path is not None else ""
    if not isinstance(text, str) or text.strip() == "":
        raise InputError("an empty path", field=flag)
    if "\x00" in text:
        raise InputError("a path with a NUL character", field=flag)
    return Path(text)


#: Folders of the operating system: an output is never written into one (``--out /``,
#: ``--out /etc``), nor anywhere under those of :data:`_SYSTEM_TREES`.
_SYSTEM_FOLDERS = ("/", "/bin", "/boot", "/dev", "/etc", "/lib", "/lib32", "/lib64", "/proc",
                   "/run", "/sbin", "/sys", "/usr", "/var")
_SYSTEM_TREES = ("/bin", "/boot", "/dev", "/etc", "/lib", "/lib32", "/lib64", "/proc", "/sbin",
                 "/sys", "/usr")


def _check_not_system(folder: Path, target: Path, flag) -> None:
    """InputError when ``folder`` (where an output would be written) is a system folder."""
    real = os.path.realpath(folder)
    if real in _SYSTEM_FOLDERS or any(real.startswith(t + "/") for t in _SYSTEM_TREES):
        raise InputError(f"would write into the system folder {real}: choose a folder of "
                         f"your own", target, flag)


def _stat(path: Path, flag):
    """os.stat following links, None if the path does not exist; InputError for an
    unusable path (name too long, a loop of links, permission)."""
    try:
        return path.stat()
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        raise InputError("is under a regular file, not a folder", path, flag) from None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise InputError("is a loop of symbolic links", path, flag) from None
        raise InputError(f"cannot be used: {e.strerror or e}", path, flag) from None


def _existing_ancestor(path: Path, flag) -> Path:
    """The nearest existing folder at or above ``path``; InputError if it is a file."""
    p = Path(os.path.abspath(path))
    while True:
        st = _stat(p, flag)
        if st is not None:
            if not os.path.isdir(p):
                raise InputError(f"cannot be created: {p} is a regular file, not a folder",
                                 path, flag)
            return p
        if p.parent == p:
            return p
        p = p.parent


def _check_writable(folder: Path, target: Path, flag) -> None:
    """A probe file can be created (and removed) in ``folder``: read-only folders and read-only
    file systems fail here, before any work. (Permission bits alone do not tell: root ignores
    them, a read-only mount does not show in them.)"""
    if not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"cannot be written: no write permission in {folder}", target, flag)
    try:
        fd, probe = tempfile.mkstemp(prefix=_PROBE_PREFIX, dir=folder)
    except OSError as e:
        raise InputError(f"cannot be written: {e.strerror or e} in {folder}", target, flag) from None
    os.close(fd)
    os.unlink(probe)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _check_not_input(target: Path, inputs, flag) -> None:
    for inp in inputs:
        if inp is None or "\x00" in os.fspath(inp):
            continue  # an unusable input name is its reader's InputError
        inp = Path(inp)
        if (inp.is_dir() and target.suffix.lower() == ".csv" and target.exists()
                and _same_file(target.parent, inp)):
            raise InputError(f"is one of the logs of the input folder {inp}; writing it would "
                             "destroy that log. Choose another output", target, flag)
        if inp.exists() and not inp.is_dir() and target.exists() and _same_file(target, inp):
            raise InputError(f"is also an input ({inp}); writing it would destroy the input. "
                             "Choose another output", target, flag)
        if not target.exists() and os.path.realpath(target) == os.path.realpath(inp):
            raise InputError(f"is also an input ({inp})", target, flag)


def check_file(path, inputs=(), flag: str = "--out") -> Path:
    """Preflight of an output *file*; returns the path. InputError (exit 2) if it is a folder,
    under a regular file, not writable, or one of ``inputs``."""
    path = _as_path(path, flag)
    st = _stat(path, flag)
    if path.is_symlink() and st is None:  # a dangling link: written through to its target
        target = Path(os.path.realpath(path))
        if not target.parent.is_dir():
            raise InputError("is a symbolic link into a folder that does not exist", path, flag)
    if st is not None and path.is_dir():
        raise InputError("is a folder; give a file name", path, flag)
    if st is not None and not path.is_file():
        raise InputError("exists and is not a regular file", path, flag)
    real = Path(os.path.realpath(path))
    folder = _existing_ancestor(real.parent, flag)
    _check_writable(folder, path, flag)
    _check_not_system(real.parent, path, flag)
    _check_not_input(path, inputs, flag)
    return path


def check_folder(path, inputs=(), files=(), flag: str = "--out") -> Path:
    """Preflight of an output *folder* that will receive ``files`` (names relative to it);
    returns the path. InputError (exit 2) if it exists and is not a folder, is under a regular
    file, cannot be written, or one of its files would be one of ``inputs``."""
    path = _as_path(path, flag)
    st = _stat(path, flag)
    if st is not None and not path.is_dir():
        raise InputError("exists and is not a folder", path, flag)
    folder = _existing_ancestor(path, flag)
    _check_writable(folder, path, flag)
    _check_not_system(path, path, flag)
    for name in files:
        target = path / name
        tst = _stat(target, flag) if st is not None else None
        if tst is not None and target.is_dir() and not str(name).endswith("/"):
            raise InputError(f"holds a folder named {name}, where this command writes a file",
                             path, flag)
        _check_not_input(target, inputs, flag)
    return path


# -- locks ------------------------------------------------------------------------------------

def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False
    return True


def _read_holder(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text() or "{}")
        return doc if isinstance(doc, dict) else {}
    except (OSError, ValueError):
        return {}


def _describe(holder: dict) -> str:
    if not holder:
        return "another run (no details recorded)"
    return (f"{holder.get('command', 'hydroarc')} (pid {holder.get('pid', '?')} on "
            f"{holder.get('host', '?')}, started {holder.get('started', '?')})")


class FolderLock:
    """An exclusive lock on an output folder: ``DIR/.hydroarc.lock``, held with ``flock`` and
    naming its holder (pid, host, start time, command). The kernel releases ``flock`` when the
    holder dies, so the lock file of a killed run is taken over by the next one (the stale
    holder is named in a note). ``acquire`` raises InputError (exit 2) naming the live holder."""

    def __init__(self, folder, command: str = "hydroarc", name: str = LOCK_NAME,
                 flag: str = "--out"):
        self.folder, self.command, self.flag = Path(folder), command, flag
        self.path = self.folder / name
        self.fd = None
        self.took_over = None

    def acquire(self) -> "FolderLock":
        import fcntl

        for _ in range(20):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                os.close(fd)
                if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                    raise InputError(f"cannot lock the output folder: {e.strerror}",
                                     self.folder, self.flag) from None
                holder = {}
                for _ in range(20):  # the holder writes its details right after locking
                    holder = _read_holder(self.path)
                    if holder:
                        break
                    import time

                    time.sleep(0.01)
                raise InputError(f"is in use by {_describe(holder)}: wait for that run to end "
                                 f"or choose another {self.flag}", self.folder, self.flag) from None
            # Locked; make sure the file was not removed (released) meanwhile.
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            old = _read_holder(self.path)
            if old and old.get("pid") != os.getpid():
                self.took_over = old
            info = {"command": self.command, "pid": os.getpid(), "host": socket.gethostname(),
                    "started": _now(), "argv": list(RUN_ARGV)}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
            self.fd = fd
            return self
        raise InputError("cannot lock the output folder (it keeps changing)", self.folder,
                         self.flag)

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).astimezone().isoformat(timespec="seconds")


# -- claims: lock, snapshot, manifest, stale files ----------------------------------------------

def _snapshot(folder: Path, only=None) -> dict | None:
    """{relative path: (inode, mtime_ns, size)} of the files under ``folder`` (None if too
    many), or of the names ``only``. The lock, the manifest and probe files are left out."""
    out = {}
    if not folder.is_dir():
        return out
    if only is not None:
        for name in only:
            try:
                st = (folder / name).lstat()
            except OSError:
                continue
            out[name] = (st.st_ino, st.st_mtime_ns, st.st_size)
        return out
    n = 0
    for root, dirs, files in os.walk(folder):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        for name in files:
            n += 1
            if n > MAX_SNAPSHOT_ENTRIES:
                return None
            if name in (LOCK_NAME, MANIFEST_NAME) or name.startswith(_PROBE_PREFIX) \
                    or name.endswith(".tmp"):
                continue
            p = Path(root) / name
            try:
                st = p.lstat()
            except OSError:
                continue
            out[p.relative_to(folder).as_posix()] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return out


def _read_manifest(folder: Path) -> dict:
    p = folder / MANIFEST_NAME
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT:
        return {}
    runs = doc.get("runs")
    return runs if isinstance(runs, dict) else {}


@dataclass
class Claim:
    """One command's hold on an output folder (see the module docstring)."""

    command: str
    folder: Path
    inputs: tuple = ()
    manifest: bool = True
    lock: FolderLock | None = None
    before: dict | None = field(default_factory=dict)
    created: list = field(default_factory=list)
    started: str = field(default_factory=_now)
    only: tuple | None = None  # a file output: just these names of the folder
    keep: tuple = ()  # names (relative to the folder) a rerun never removes as stale

    def written(self) -> list:
        """Files under the folder that this run created or replaced."""
        after = _snapshot(self.folder, self.only)
        if after is None or self.before is None:
            return []
        return sorted(k for k, v in after.items() if self.before.get(k) != v)

    def _protected(self, rel: str) -> bool:
        p = self.folder / rel
        return any(inp is not None and Path(inp).exists() and _same_file(p, Path(inp))
                   for inp in self.inputs)

    def finish(self, rc: int, crashed: bool = False) -> list:
        """Close the claim: exit 2 removes what this run created; otherwise the manifest is
        written and stale files removed (not after a crash). Returns the stale files removed."""
        removed, empty = [], rc == 2
        try:
            if rc == 2:
                for rel in self.written():
                    if self.before is not None and rel not in self.before:
                        try:
                            (self.folder / rel).unlink()
                        except OSError:
                            pass
                return removed
            if not self.manifest or self.before is None:
                return removed
            written = self.written()
            if crashed and not written and self.created:
                empty = True  # a folder this run made and left empty: removed below
                return removed
            runs = _read_manifest(self.folder)
            previous = runs.get(self.command, {})
            listed = [f.get("path") for f in previous.get("files", []) if isinstance(f, dict)]
            now = _snapshot(self.folder) or {}
            stale = set()
            for rel in now:
                if rel in written:
                    continue
                # the manifest is the only list of what a rerun may remove: a file it does
                # not list was not written by this command (the user's, another tool's)
                if rel in listed:
                    stale.add(rel)
            stale = {s for s in stale if not self._protected(s) and s not in self.keep}
            if not crashed:
                for rel in sorted(stale):
                    try:
                        (self.folder / rel).unlink()
                        removed.append(rel)
                    except OSError:
                        pass
            files = []
            for rel in written:
                p = self.folder / rel
                try:
                    files.append({"path": rel, "bytes": p.stat().st_size,
                                  "sha256": jsonfiles.sha256_file(p)})
                except OSError:
                    pass
            entry = {"command": self.command, "argv": list(RUN_ARGV), "started": self.started,
                     "finished": _now(), "exit_code": int(rc), "complete": not crashed,
                     "files": files}
            if rc in (130, 143):  # SIGINT, SIGTERM
                entry["interrupted"] = "SIGTERM" if rc == 143 else "SIGINT"
            if crashed:
                entry["files"] += [f for f in previous.get("files", []) if isinstance(f, dict)
                                   and f.get("path") not in written and f.get("path") in now]
                entry["stale_kept"] = sorted(stale)
            runs[self.command] = entry
            doc = {"format": MANIFEST_FORMAT, "version": 1,
                   "note": "files written by hydroarc commands in this folder, per command; "
                           "each rerun removes its own files that it did not write again",
                   "runs": runs}
            if self.folder.is_dir():
                jsonfiles.write_atomic(self.folder / MANIFEST_NAME, jsonfiles.dumps(doc))
            return removed
        finally:
            if self.lock is not None:
                self.lock.release()
            if empty:
                for d in reversed(self.created):
                    try:
                        d.rmdir()  # only if empty
                    except OSError:
                        pass


#: The claims of the running command, closed by :func:`finish`.
_ACTIVE: list = []
#: The command line of the running command (set by the CLI; recorded in locks and manifests).
RUN_ARGV: list = []


def claim(command: str, folder, inputs=(), files=(), lock: bool = True, keep=(),
          manifest: bool = True, flag: str = "--out") -> Claim:
    """Preflight ``folder`` (:func:`check_folder`), create it, lock it (``lock``) and
    snapshot it; :func:`finish` closes the claim when the command ends. Call it after every
    other input check and before any computation. ``command`` is e.g. ``"hydroarc tune"``;
    A rerun removes the files the previous run of ``command`` listed in the folder's manifest
    and did not write again, nothing else."""
    folder = check_folder(folder, inputs, files, flag)
    created = _make_folder(Path(os.path.abspath(folder)), folder, flag)
    c = Claim(command, folder, tuple(inputs), manifest, created=created, keep=tuple(keep))
    try:
        if lock:
            c.lock = FolderLock(folder, command, flag=flag).acquire()
            if c.lock.took_over:
                print(f"{command}: note: taking over the lock of "
                      f"{_describe(c.lock.took_over)}, which is no longer running",
                      file=sys.stderr)
        c.before = _snapshot(folder)
    except BaseException:
        c.finish(2)
        raise
    _ACTIVE.append(c)
    return c


def _make_folder(folder: Path, shown, flag: str) -> list:
    """Create ``folder`` (and its missing parents); returns the folders this created, outermost
    first, so a run that writes nothing can remove them again. InputError names ``shown``."""
    created = []
    p = folder
    while not p.exists():
        created.append(p)
        p = p.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"cannot be created: {e.strerror or e}", shown, flag) from None
    return list(reversed(created))


def lock_file_output(command: str, path, inputs=(), flag: str = "--out") -> Claim:
    """Preflight an output *file* (:func:`check_file`) and lock it against a concurrent run
    writing the same file (``.NAME.hydroarc.lock`` beside it). No manifest: one file."""
    path = check_file(path, inputs, flag)
    folder = Path(os.path.realpath(path)).parent
    created = _make_folder(folder, path, flag)
    name = Path(os.path.realpath(path)).name
    c = Claim(command, folder, tuple(inputs), manifest=False,
              created=created, only=(name,))
    try:
        c.lock = FolderLock(folder, command, name=f".{name}.hydroarc.lock",
                            flag=flag).acquire()
        c.before = _snapshot(folder, c.only)
    except BaseException:
        c.finish(2)
        raise
    _ACTIVE.append(c)
    return c


def finish(rc: int, crashed: bool = False) -> list:
    """Close every claim of this command (the CLI calls it once, with the exit code)."""
    removed = []
    while _ACTIVE:
        c = _ACTIVE.pop()
        try:
            removed += [str(c.folder / r) for r in c.finish(rc, crashed)]
        except Exception as e:  # never mask the command's own outcome
            print(f"{c.command}: warning: could not finish {c.folder}: {e}", file=sys.stderr)
    return removed


def active_folders() -> list:
    """The outputs the running command has claimed (folders, or the file of a file output)."""
    return [c.folder / c.only[0] if c.only else c.folder for c in _ACTIVE]


def check_input_names(paths, flag: str) -> None:
    """Input paths the operating system cannot open at all (a NUL character) as InputError."""
    for p in paths:
        if p is not None and "\x00" in os.fspath(p):
            raise InputError("is not a usable file name (it holds a NUL character)",
                             repr(os.fspath(p)), flag)


# -- one-line claims for the commands of other modules -------------------------------------------

#: hydroarc tune's files (tuning.tune.write_outputs, the checkpoint, the Pareto front).
TUNE_FILES = ("gains.json", "history.csv", "validation.json", "tuning.png", "checkpoint.json")
#: hydroarc pipeline's files (hydroarc.pipeline: one sub-folder per stage).
PIPELINE_FILES = ("report.md", "identify/params.json", "tune/gains.json", "pipeline.toml")


def claim_tune(out, args) -> Claim:
    """``hydroarc tune``: preflight, lock and manifest of ``--out`` (call after the other input
    checks, before any computation)."""
    inputs = tuple(getattr(args, a, None) for a in ("params", "init", "reference", "accept"))
    # a resumed run reads its checkpoint and may rewrite it: never stale (a run that had
    # nothing left to do would otherwise delete it, and the next --resume would fail)
    keep = ("checkpoint.json",) if getattr(args, "resume", False) else ()
    return claim("hydroarc tune", out, inputs=inputs, files=TUNE_FILES, keep=keep)


def claim_pipeline(out, args) -> Claim:
    """``hydroarc pipeline``: preflight, lock and manifest of ``--out`` (same contract)."""
    inputs = tuple(getattr(args, "logs", None) or ())
    return claim("hydroarc pipeline", out, inputs=inputs, files=PIPELINE_FILES)


def diverged_exit(prog: str, validation, where) -> int:
    """The exit code of a finished tuning: 1 when a held-out validation rollout diverged (a
    non-finite command or state, or a state outside the physical limits: printed with the
    cause and step), else 0. The outputs are written either way."""
    acc = getattr(validation, "acceptance", None) or {}
    crit = [c for c in acc.get("criteria", []) if isinstance(c, dict)
            and c.get("kind") == "diverged" and not c.get("passed", True)]
    rows = [d for c in crit for d in (c.get("detail") or {}).get("diverged", [])]
    if not crit:
        return 0
    first = rows[0] if rows else {}
    at = (f" (first: {first.get('cause_text', '?')} at step {first.get('step', '?')}, seed "
          f"{first.get('seed', '?')}, plant {first.get('perturbation') or 'nominal'})"
          if rows else "")
    print(f"{prog}: {len(rows) or 'some'} held-out validation rollout(s) diverged{at}; the "
          f"outputs are written in {where}, see validation.json", file=sys.stderr)
    return 1
