"""Settings of :func:`identification.identify`: what to fit, how, and where a verdict turns."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

from hydroarc_jax import plant_files
from hydroarc_jax.errors import InputError
from hydroarc_jax.params import NUMERIC_FIELDS, PlantParams
from hydroarc_jax.plant import PlantConfig

from . import dynamic_fit as dfit
from . import uncertainty as unc
from .logs import LoadOptions
from .windows import WindowOptions

#: Parameters this workbench can identify (the rest of PlantParams is taken from --init).
IDENTIFIABLE = tuple(dfit.FITTABLE)

#: Prior standard deviation of a parameter the logs cannot identify, relative to the plant
#: file's value, when that file carries no ``std_errors`` for it (a parameter file written by
#: ``identify`` does). Used to hold the parameter at a stated prior and to propagate that
#: uncertainty into the other parameters' intervals. Deliberately wide: "about right to a
#: factor of 1.5-2" is what a datasheet or the paper's values say about another machine.
DEFAULT_PRIOR_REL_STD = {"kq1": 0.2, "kq2": 0.2, "beta_e": 0.5, "Fc": 0.5, "Fs": 0.5, "vs": 0.5,
                         "b_v": 0.5, "valve_hz": 0.3, "valve_zeta": 0.3}
#: Absolute prior std of the parameters whose plant-file value is usually 0 (SI). Ctm 1e-13
#: m^3/(s Pa) is 0.7 cm^3/s (42 ml/min) across the piston at 70 bar: a worn piston seal.
DEFAULT_PRIOR_ABS_STD = {"valve_offset": 0.05, "Ctm": 1e-13, "Cem1": 1e-13, "Cem2": 1e-13}
COVARIANCES = ("robust", "gauss-newton", "segments", "logs")


@dataclass(frozen=True)
class VerdictThresholds:
    """Where a fit stops being ``ok`` (``warning``) or becomes ``failed``.

    residual_ratio_*: residual variance of a channel (all logs, or one log) over the noise
      variance estimated from the logs themselves; 1 when the model explains everything but
      the sensor noise. A unit slip or a wrong model shows as a ratio in the hundreds.
    factor_*: an estimate this many times above or below the plant file's value.
    whiteness_share: share of (log, channel) residual series failing the Ljung-Box test above
      which the fit is flagged as showing model mismatch.
    """

    residual_ratio_warn: float = 2.0
    residual_ratio_fail: float = 25.0
    factor_warn: float = 3.0
    factor_fail: float = 10.0
    beta_e_range: tuple = (2.0e7, 2.5e9)
    whiteness_share: float = 0.10


@dataclass(frozen=True)
class IdentifyConfig:
    """Settings of :func:`identify` (frozen; ``dataclasses.replace`` to change one).

    fix: {name: value} (or ['name=value']) held fixed; any PlantParams field.
    columns: column-name map {file column: canonical name}.
    payloads: {log file (path or name): payload in kg} for logs whose files do not say it.
    fit_offset / fit_valve / fit_leakage: also estimate the valve null offset / the valve
      bandwidth ``valve_hz`` (default on: it is dropped, with a warning, when the logs carry
      no information on it) / the leakages Ctm, Cem1, Cem2.
    per_direction: also report one flow gain per direction from the static stage.
    dynamic: run the dynamic stage (False: static estimates only).
    segment_s, prefix_s: multiple-shooting segment length and spool warm-up, s.
    max_iter: Levenberg-Marquardt iteration limit per pass.
    max_rel_std: a parameter whose relative standard error would exceed this is not
      identifiable: it is held at its prior (the plant file's value).
    covariance: "robust" (default; see :func:`identification.uncertainty.robust_uncertainty`),
      "gauss-newton", "segments" or "logs" (cluster-robust sandwich over segments or logs).
    valve_model: "auto" (default): fit with ``plant_config``'s valve (first order), and when
      its residuals show model mismatch also fit a second-order valve (valve_zeta free) and
      keep it if it explains the logs significantly better; "config": ``plant_config`` only.
    delay_samples: a measurement delay (samples) between the command and x, p1, p2; "auto"
      (default): 0, and 1 or 2 tried when the residuals show mismatch.
    leakage_search: when the residuals still show mismatch, also try freeing the cross-port
      leakage Ctm (held at the plant file's value otherwise); kept if significant.
    carry_priors: parameters not estimated but held at the plant file's value whose prior
      uncertainty is carried into the intervals (default: the cross-port leakage Ctm, which
      the plant file sets to 0 and no steady test can tell from a flow-gain error).
    propagate_held: add the held parameters' prior uncertainty to the other intervals
      (False: the intervals are conditional on the held values, and say so).
    prior_std: {name: std} (SI) of the held parameters' priors; default: the init file's
      ``std_errors``, else :data:`DEFAULT_PRIOR_REL_STD`.
    """

    fix: Mapping | Sequence | None = None
    columns: Mapping | None = None
    payloads: Mapping | None = None
    fit_offset: bool = False
    fit_valve: bool = True
    fit_leakage: bool = False
    per_direction: bool = True
    dynamic: bool = True
    segment_s: float = 0.5
    prefix_s: float = 0.3
    max_iter: int = 40
    max_rel_std: float = unc.MAX_REL_STD
    covariance: str = "robust"
    valve_model: str = "auto"
    delay_samples: int | str = "auto"
    leakage_search: bool = True
    carry_priors: tuple = ("Ctm",)
    propagate_held: bool = True
    prior_std: Mapping | None = None
    plant_config: PlantConfig = PlantConfig()
    load_options: LoadOptions = LoadOptions()
    window_options: WindowOptions = WindowOptions()
    verdict: VerdictThresholds = VerdictThresholds()

    def __post_init__(self):
        # Mappings are stored as sorted tuples of pairs, so the object stays hashable.
        fixed = parse_fixes(self.fix)
        object.__setattr__(self, "fix", tuple(sorted(fixed.items())))
        if self.columns is not None and not isinstance(self.columns, tuple):
            object.__setattr__(self, "columns", tuple(dict(self.columns).items()))
        if self.payloads is not None and not isinstance(self.payloads, tuple):
            pl = {}
            for k, v in dict(self.payloads).items():
                try:
                    kg = float(v)
                except (TypeError, ValueError):
                    kg = float("nan")
                if not (math.isfinite(kg) and kg >= 0):
                    raise InputError(f"{k}: payload must be a number >= 0 kg, got {v!r}",
                                     field="payload_kg")
                pl[str(k)] = kg
            object.__setattr__(self, "payloads", tuple(sorted(pl.items())))
        if self.prior_std is not None and not isinstance(self.prior_std, tuple):
            ps = {}
            for k, v in dict(self.prior_std).items():
                if k not in dfit.FITTABLE:
                    raise InputError(f"unknown parameter {k!r}; valid: {', '.join(dfit.FITTABLE)}",
                                     field="prior_std")
                if not (math.isfinite(float(v)) and float(v) > 0):
                    raise InputError(f"{k}: prior std must be > 0, got {v!r}", field="prior_std")
                ps[k] = float(v)
            object.__setattr__(self, "prior_std", tuple(sorted(ps.items())))
        if not self.segment_s > 0:
            raise InputError(f"must be > 0, got {self.segment_s!r}", field="segment_s")
        if not self.prefix_s > 0:
            raise InputError(f"must be > 0, got {self.prefix_s!r}", field="prefix_s")
        if int(self.max_iter) < 1:
            raise InputError(f"must be >= 1, got {self.max_iter!r}", field="max_iter")
        if self.valve_model not in ("auto", "config"):
            raise InputError(f"unknown valve_model {self.valve_model!r}; valid: auto, config",
                             field="valve_model")
        if not (self.delay_samples == "auto" or (isinstance(self.delay_samples, int)
                                                  and 0 <= self.delay_samples <= 50)):
            raise InputError(f"must be 'auto' or 0..50 samples, got {self.delay_samples!r}",
                             field="delay_samples")
        object.__setattr__(self, "carry_priors", tuple(self.carry_priors))
        bad = [n for n in self.carry_priors if n not in dfit.FITTABLE]
        if bad:
            raise InputError(f"unknown parameter(s) {bad}; valid: {', '.join(dfit.FITTABLE)}",
                             field="carry_priors")
        if self.covariance not in COVARIANCES:
            raise InputError(f"unknown covariance {self.covariance!r}; valid: {', '.join(COVARIANCES)}",
                             field="covariance")

    @property
    def fixed(self) -> dict:
        return dict(self.fix)

    @property
    def column_map(self) -> dict | None:
        return dict(self.columns) if self.columns is not None else None



def parse_fixes(items) -> dict:
    """['beta_e=2.5e8', ...] or {name: value} -> {name: float}; unknown names list the valid."""
    if not items:
        return {}
    if isinstance(items, Mapping):
        pairs = list(items.items())
    else:
        pairs = []
        for it in items:
            if isinstance(it, tuple) and len(it) == 2:
                pairs.append(it)
                continue
            if "=" not in it:
                raise InputError(f"--fix {it!r} is not NAME=VALUE", field="fix")
            k, v = it.split("=", 1)
            pairs.append((k.strip(), v.strip()))
    out = {}
    for k, v in pairs:
        if k not in NUMERIC_FIELDS:
            raise InputError(f"--fix: unknown parameter {k!r}; valid names: "
                             f"{', '.join(NUMERIC_FIELDS)}", field=k)
        try:
            val = float(v)
        except (TypeError, ValueError):
            raise InputError(f"--fix {k}: {v!r} is not a number", field=k) from None
        if not math.isfinite(val):
            raise InputError(f"--fix {k}: {v!r} is not finite", field=k)
        out[k] = val
    return out


def resolve_init(init) -> PlantParams:
    if init is None:
        return plant_files.load_params()
    if isinstance(init, PlantParams):
        return init
    return plant_files.load_params(init)


def init_std_errors(init) -> dict:
    """The ``std_errors`` of an init parameter file (written by identify), if any."""
    if not isinstance(init, (str, Path)):
        return {}
    try:
        doc = json.loads(Path(init).read_text())
    except (OSError, ValueError):
        return {}
    se = doc.get("std_errors") if isinstance(doc, dict) else None
    if not isinstance(se, dict):
        return {}
    out = {}
    for k, v in se.items():
        if isinstance(v, (int, float)) and math.isfinite(v) and v > 0:
            out[k] = float(v)
    return out


def held_priors(names, base: PlantParams, init, cfg: IdentifyConfig) -> dict:
    """{name: (value, std, source)} the prior a parameter is held at when the logs cannot
    identify it: the plant file's value; its std from ``prior_std``, the file's
    ``std_errors``, or the default table."""
    given = dict(cfg.prior_std or ())
    from_file = init_std_errors(init)
    out = {}
    for n in names:
        v = float(getattr(base, n))
        if n in given:
            out[n] = (v, given[n], "prior_std given")
        elif n in from_file:
            out[n] = (v, from_file[n], "std_errors of the init file")
        elif n in DEFAULT_PRIOR_REL_STD and v != 0:
            r = DEFAULT_PRIOR_REL_STD[n]
            out[n] = (v, r * abs(v), f"default prior ({r:.0%} of the plant file's value)")
        else:
            a = DEFAULT_PRIOR_ABS_STD.get(n, DEFAULT_PRIOR_REL_STD.get(n, 0.5) * max(abs(v), 1e-300))
            out[n] = (v, a, f"default prior (std {a:.3g})")
    return out



def free_parameters(fixed, fit_offset=False, fit_valve=False, fit_leakage=False) -> tuple:
    """The parameters the dynamic stage estimates for these flags, less the fixed ones."""
    names = list(dfit.DEFAULT_FREE)
    if fit_valve:
        names.append("valve_hz")
    if fit_offset:
        names.append("valve_offset")
    if fit_leakage:
        names += ["Ctm", "Cem1", "Cem2"]
    return tuple(n for n in names if n not in fixed)

