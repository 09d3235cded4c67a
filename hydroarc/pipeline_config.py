"""Every option of a pipeline run in one object, read from and written to TOML.

:class:`PipelineConfig` holds what ``hydroarc pipeline`` takes (its flags, by the same names
with ``_`` for ``-``), ``hydroarc pipeline --config FILE`` reads it from a TOML file, and every
run writes the config it actually used to ``OUT/pipeline.toml`` (paths absolute, defaults
resolved), so ``hydroarc pipeline --config OUT/pipeline.toml --out NEW`` repeats the run.

A key the config does not know is an error naming the key (a misspelt ``iteratons = 60``
must not run the default silently); so is a value of the wrong type. No JAX import here:
``hydroarc pipeline --help`` and the argument checks read this module.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from hydroarc_jax.errors import InputError
from hydroarc_jax.export import toml_value

try:  # Python >= 3.11
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - Python 3.10: the tomli backport
    import tomli as _toml

#: The file a pipeline run writes its settings to, inside ``--out``.
CONFIG_FILE = "pipeline.toml"
CONFIG_FORMAT = "hydroarc.pipeline_config"


@dataclass(frozen=True)
class PipelineConfig:
    """The settings of one pipeline run (see :func:`hydroarc.pipeline.run_pipeline` for what
    each means). ``None`` means "the default": ``init`` the controller's bundled gains (the
    paper's gains for ARC1, what an un-commissioned machine runs), ``reference`` the start,
    ``accept`` the bundled acceptance spec; an empty ``logs`` the bundled synthetic logs, an
    empty ``payloads_kg`` the acceptance spec's payload grid. ``schedule_start``: also try
    the start with the adaptation's standstill schedule switched on (see
    :func:`hydroarc.pipeline.start_candidates`)."""

    logs: tuple = ()
    out: str = "out/pipeline"
    controller: str = "arc1"
    init: str | None = None
    reference: str | None = None
    candidates: tuple = ()
    schedule_start: bool = True
    accept: str | None = None
    method: str = "cma"
    iterations: int = 30
    popsize: int = 12
    sigma0: float = 0.3
    cma_seed: int = 1
    tune: tuple = ("kp", "k2s", "k3s", "gamma1", "gamma2", "gamma_hold", "v_adapt", "w3")
    experiments: tuple = ("fast-p2p", "sine", "slow-p2p")
    payloads_kg: tuple = ()  # empty: the acceptance spec's payload grid (the gate's)
    allow_payload_outside: bool = False
    seeds: int = 1
    horizon_s: float = 4.0
    horizons: str = "sine=full"
    formats: tuple = ("json", "toml", "c-header")
    resume: bool = False
    force: bool = False

    def __post_init__(self):
        for name in ("logs", "candidates", "tune", "experiments", "formats"):
            v = getattr(self, name)
            object.__setattr__(self, name, tuple(str(x) for x in v))
        object.__setattr__(self, "payloads_kg", tuple(float(p) for p in self.payloads_kg))

    # -- reading -------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, doc: dict, source=None, base: "PipelineConfig | None" = None):
        """A config from ``doc`` over ``base`` (default: the defaults). Unknown keys and
        values of the wrong type raise :class:`InputError` naming ``source`` and the key."""
        base = base or cls()
        fields = {f.name: f for f in dataclasses.fields(cls)}
        doc = {k: v for k, v in doc.items() if k != "format"}
        kw = {}
        for key, value in doc.items():
            if key not in fields:
                raise InputError(f"unknown key {key!r}; valid keys: {', '.join(fields)}",
                                 source, key)
            kw[key] = _check(key, value, getattr(cls(), key), source)
        return dataclasses.replace(base, **kw)

    @classmethod
    def load(cls, path, base: "PipelineConfig | None" = None) -> "PipelineConfig":
        """Read a TOML config file (relative paths in it are taken from the file's folder)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, ValueError) as e:  # ValueError: a NUL in the path, not UTF-8
            raise InputError(f"cannot read the config file ({getattr(e, 'strerror', None) or e})",
                             path) from None
        try:
            doc = _toml.loads(text)
        except _toml.TOMLDecodeError as e:
            raise InputError(f"not valid TOML: {e}", path) from None
        fmt = doc.get("format", CONFIG_FORMAT)
        if fmt != CONFIG_FORMAT:
            raise InputError(f"format is {fmt!r}, expected {CONFIG_FORMAT!r}", path, "format")
        cfg = cls.from_dict(doc, path, base)
        here = path.resolve().parent
        rel = lambda p: str(p if Path(p).is_absolute() else here / p)
        repl = {}
        for key in ("init", "reference", "accept"):
            if key in doc and getattr(cfg, key) is not None:
                repl[key] = rel(getattr(cfg, key))
        for key in ("logs", "candidates"):
            if key in doc:
                repl[key] = tuple(rel(p) for p in getattr(cfg, key))
        if "out" in doc:
            repl["out"] = rel(cfg.out)
        return dataclasses.replace(cfg, **repl)

    # -- writing -------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to_toml(self) -> str:
        """The config as TOML (``None`` values are left out: absent means the default)."""
        lines = [f'format = "{CONFIG_FORMAT}"']
        for key, value in self.to_dict().items():
            if value is None:
                continue
            lines.append(f"{key} = {toml_value(value)}")
        return "\n".join(lines) + "\n"


def _check(key: str, value, default, source):
    """``value`` of config key ``key`` checked against the type of its default."""
    def bad(what):
        raise InputError(f"must be {what}, got {value!r}", source, key)

    if key in ("init", "reference", "accept"):
        if not isinstance(value, str) or not value:
            bad("a file path (a string)")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            bad("true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            bad("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            bad("a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            bad("a string")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list):
            bad("a list")
        if key == "payloads_kg":
            if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
                bad("a list of numbers")
        elif not all(isinstance(x, str) for x in value):
            bad("a list of strings")
        return tuple(value)
    return value  # pragma: no cover - every field has a typed default


__all__ = ["PipelineConfig", "CONFIG_FILE", "CONFIG_FORMAT"]
