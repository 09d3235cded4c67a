"""Plant identification from logged constant-velocity tests (issue 3).

CSV logs -> steady windows -> static flow-gain and friction fit -> multiple-shooting
output-error fit of the differentiable plant (beta_e, refined gains and friction) ->
Gauss-Newton uncertainty -> params.json (+ report). Entry points::

    from identification import identify, synth_logs
    logs = synth_logs("logs/", seed=1)          # synthetic test set from a known truth plant
    res = identify(["logs/"])
    res.save("params.json"); res.write_report("report/")

See docs/identification.md for the log format and the method.
"""

import hydroarc_jax  # noqa: F401  (float64 before any array is built)

from .api import IDENTIFIABLE, IdentificationResult, identify
from .logs import Log, LoadOptions, load_log, load_logs
from .synth import default_truth, synth_logs

__all__ = ["identify", "IdentificationResult", "IDENTIFIABLE", "synth_logs", "default_truth",
           "Log", "LoadOptions", "load_log", "load_logs"]
