"""The JSON files layer: reading a JSON input safely, writing any file atomically, the one
sanitiser that turns numpy/JAX values into strict JSON, the one hashing helper, and the bundled
data folder.

:func:`read_json` refuses what :mod:`json` would accept silently or crash on (duplicate keys,
over-long integers, overflowing floats, deep nesting, non-UTF-8 bytes), each as an
:class:`~hydroarc_jax.errors.InputError` naming the file, the line and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import tempfile
from pathlib import Path
from typing import Any

from . import input_limits as limits
from .errors import InputError


# -- bundled data ------------------------------------------------------------------------

def data_dir() -> Path:
    """The folder with the default parameter/gains files and the bundled logs.

    Installed wheels carry the repository's top-level ``data/`` as ``hydroarc_jax/data``;
    in a source checkout (editable install, tests) the top-level folder itself is used.
    """
    packaged = Path(__file__).resolve().parent / "data"
    if packaged.is_dir():
        return packaged
    return Path(__file__).resolve().parent.parent / "data"


def data_path(name: str) -> Path:
    return data_dir() / name


# -- atomic writes -----------------------------------------------------------------------

def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write a file so that readers see either the old content or the whole new one: the
    data goes to a temporary file in the same folder, is flushed to disk, then renamed.

    A symbolic link is written through: its target gets the new content and the link stays
    (renaming over the link would replace it and leave the target stale).
    """
    path = Path(path)
    if path.is_symlink():
        path = Path(os.path.realpath(path))
        if not path.parent.is_dir():
            raise InputError("is a symbolic link into a folder that does not exist", path)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600; give the file the mode a plain open() would have.
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def to_jsonable(obj: Any, nonfinite_as_null: bool = False):
    """numpy / JAX scalars and arrays, tuples and nested containers to plain Python, for
    :func:`json.dumps`. ``nonfinite_as_null``: NaN and inf become ``None`` (a limit that is not
    set, a metric of a diverged run: the files are strict JSON); otherwise they are kept and
    :func:`dumps` refuses them."""
    if isinstance(obj, dict):
        return {k: to_jsonable(v, nonfinite_as_null) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, nonfinite_as_null) for v in obj]
    if hasattr(obj, "tolist"):
        return to_jsonable(obj.tolist(), nonfinite_as_null)
    if nonfinite_as_null and isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps(obj) -> str:
    # repr-exact floats: json writes the shortest string that round-trips a float64.
    return json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"


# -- hashing ------------------------------------------------------------------------------

def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes (read in blocks: a log may be large)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def canonical_json(obj) -> str:
    """The canonical text of a JSON value: sorted keys, no spaces, repr-exact floats, strict
    (NaN and inf refused). Two equal values give the same text whatever their key order."""
    return json.dumps(to_jsonable(obj), sort_keys=True, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=True)


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_json(obj) -> str:
    """Hex sha256 of :func:`canonical_json` of ``obj``."""
    return sha256_bytes(canonical_json(obj).encode())


# -- reading -----------------------------------------------------------------------------

def read_json(path, what: str = "JSON file") -> dict:
    """Read a JSON object from ``path``, refusing what :mod:`json` would accept silently or
    crash on, each as an :class:`InputError` naming the file and line (and the field where
    there is one): a file over :data:`limits.MAX_JSON_BYTES`, bytes that are not UTF-8,
    syntax errors, nesting deeper than :data:`limits.MAX_JSON_DEPTH`, integers longer than
    :data:`limits.MAX_JSON_INT_DIGITS` digits, numbers that overflow a float64 (``1e400``) and
    duplicate keys (``{"kp": 19, "kp": 1e6}``: json keeps the last one)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = f.read(limits.MAX_JSON_BYTES + 1)
    except FileNotFoundError:
        raise InputError("file not found", path) from None
    except IsADirectoryError:
        raise InputError(f"is a folder, not a {what}", path) from None
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror or e}", path) from None
    except ValueError:  # a NUL character in the name
        raise InputError("is not a usable file name (it holds a NUL character)",
                         repr(str(path))) from None
    if len(data) > limits.MAX_JSON_BYTES:
        raise InputError(f"larger than {limits.MAX_JSON_BYTES // 2**20} MiB, the limit for a "
                         f"{what}", path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}): "
                         f"not a {what}", path, line=data.count(b"\n", 0, e.start) + 1) from None
    flagged = []

    def parse_int(s):
        if len(s) - s.startswith("-") > limits.MAX_JSON_INT_DIGITS:
            flagged.append(s)
            return 0
        return int(s)

    def parse_float(s):
        v = float(s)
        if math.isinf(v):
            flagged.append(s)
        return v

    def pairs(items):
        d = dict(items)
        if len(d) != len(items):
            flagged.append("duplicate key")
        return d

    try:
        doc = json.loads(text, object_pairs_hook=pairs, parse_int=parse_int,
                         parse_float=parse_float)
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg} (column {e.colno})", path, line=e.lineno) from None
    except RecursionError:
        flagged.append("depth")
        doc = None
    if flagged or _depth(doc) > limits.MAX_JSON_DEPTH:
        msg, line, field = _locate_json_problem(text)
        raise InputError(msg, path, field or None, line)
    if not isinstance(doc, dict):
        raise InputError(f"expected a JSON object at the top level, got {type(doc).__name__}",
                         path, line=1)
    return doc


def check_format(doc: dict, path, fmt: str, known_version: int = 1) -> None:
    """The ``format`` and ``version`` of a file this package writes: a file of another format
    (a parameter file given as gains) or of a version newer than this package reads is an
    :class:`InputError` naming the field and the version; a hand-written file without them
    passes."""
    if "format" in doc and doc["format"] != fmt:
        got = doc["format"]
        raise InputError(f"is a {got!r} file, not a {fmt!r} file" if isinstance(got, str)
                         else f"expected {fmt!r}, got {got!r}", path, "format")
    if "version" in doc:
        v = doc["version"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise InputError(f"expected a version number (an integer >= 1), got {v!r}", path,
                             "version")
        if v > known_version:
            raise InputError(f"version {v} of {fmt!r} is newer than this package reads "
                             f"(version {known_version}): upgrade hydroarc_jax to read it",
                             path, "version")


def _depth(doc) -> int:
    """Nesting depth of a decoded JSON value (iterative: no recursion limit)."""
    deepest, todo = 0, [(doc, 0)]
    while todo:
        v, d = todo.pop()
        if isinstance(v, (dict, list)):
            deepest = max(deepest, d + 1)
            if d + 1 > limits.MAX_JSON_DEPTH:
                return d + 1
            todo.extend((x, d + 1) for x in (v.values() if isinstance(v, dict) else v))
    return deepest


_JSON_TOKEN = re.compile(r"""
    (?P<str>"(?:[^"\\]|\\.)*")
  | (?P<num>-?(?:0|[1-9][0-9]*)(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?)
  | (?P<open>[{\[]) | (?P<close>[}\]]) | (?P<colon>:) | (?P<comma>,)
  | (?P<ws>\s+) | (?P<other>.)""", re.VERBOSE | re.DOTALL)


def _locate_json_problem(text: str):
    """(message, line, dotted field) of the first structural problem of a syntactically valid
    JSON text: too deep, an over-long integer, a float overflow, a duplicate key."""
    stack = []  # frames: [is_object, keys seen, current key, expecting a key]

    def line(pos):
        return text.count("\n", 0, pos) + 1

    def field(extra=None):
        frames = stack[:-1] if extra is not None else stack
        keys = [f[2] for f in frames if f[0] and f[2] is not None]
        return ".".join(keys + ([extra] if extra is not None else []))

    for m in _JSON_TOKEN.finditer(text):
        kind, tok, pos = m.lastgroup, m.group(), m.start()
        top = stack[-1] if stack else None
        if kind == "open":
            if len(stack) >= limits.MAX_JSON_DEPTH:
                return (f"nested deeper than {limits.MAX_JSON_DEPTH} levels (the limit; these "
                        "files nest 4)", line(pos), field())
            stack.append([tok == "{", set(), None, tok == "{"])
        elif kind == "close":
            if stack:
                stack.pop()
        elif kind == "comma":
            if top is not None and top[0]:
                top[3] = True
        elif kind == "str" and top is not None and top[0] and top[3]:
            key = json.loads(tok)
            if key in top[1]:
                return (f"duplicate key {key!r} (JSON would keep only the last value, "
                        "silently; give each field once)", line(pos), field(key))
            top[1].add(key)
            top[2], top[3] = key, False
        elif kind == "num":
            digits = tok.lstrip("-")
            if digits.isdigit() and len(digits) > limits.MAX_JSON_INT_DIGITS:
                return (f"an integer of {len(digits)} digits (the limit is "
                        f"{limits.MAX_JSON_INT_DIGITS}; a float64 holds at most 309)",
                        line(pos), field())
            if not digits.isdigit() and math.isinf(float(tok)):
                shown = tok if len(tok) <= 40 else tok[:20] + "..." + tok[-10:]
                return (f"the number {shown} overflows a float64 (largest 1.8e308)",
                        line(pos), field())
    return "malformed JSON structure", None, None

