"""Plant identification from logged test runs of the arm.

CSV logs -> steady windows -> static flow-gain and friction fit -> multiple-shooting
output-error fit of the differentiable plant (beta_e, valve bandwidth, refined gains and
friction) -> robust uncertainty, residual checks and a verdict -> params.json (+ report).
Entry points::

    from identification import IdentifyConfig, identify, predict, segment_logs
    res = identify(["logs/"], IdentifyConfig(segment_s=0.5))
    res.status, res.reasons                     # "ok" | "warning" | "failed"
    res.save("params.json"); res.write_report("report/")
    segs = segment_logs(res.logs, res.params)
    sim = predict(res.params, segs, Ts=res.logs[0].Ts)   # (segments, samples, [x, p1, p2])

The synthetic test-log generator lives in the app layer (``hydroarc.synth_logs``).
See docs/identification.md for the log format and the method.

The public names are imported on first use (module ``__getattr__``): the log loader
(:mod:`identification.logs`) needs no JAX, so the CLI checks a log file's format before
JAX starts; the fit (:mod:`identification.api`) imports it.
"""

import hydroarc_jax  # noqa: F401  (float64 before any array is built)
from hydroarc_jax.lazy import lazy_exports

#: Public name -> the submodule that defines it.
_PUBLIC = {name: "api" for name in ("IDENTIFIABLE", "identify", "predict", "segment_logs")}
_PUBLIC.update({name: "config" for name in ("IdentifyConfig", "VerdictThresholds")})
_PUBLIC["IdentificationResult"] = "result"
_PUBLIC.update({name: "logs" for name in ("Log", "LoadOptions", "load_log", "load_logs")})

__all__ = ["identify", "IdentifyConfig", "VerdictThresholds", "IdentificationResult",
           "IDENTIFIABLE", "predict", "segment_logs", "Log", "LoadOptions", "load_log", "load_logs"]
__getattr__, __dir__ = lazy_exports(__name__, _PUBLIC)
