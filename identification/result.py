"""The typed result of :func:`identification.identify`, its summary and its parameter file."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path


from hydroarc_jax import jsonfiles, plant_files
from hydroarc_jax.params import PlantParams

from .static_fit import StaticResult

@dataclass
class IdentificationResult:
    """What :func:`identify` returns.

    params: the full plant parameter set, identified fields replaced (held ones at their prior).
    std_errors: {name: standard error} of every estimated field (SI).
    intervals: {name: (low, high)} 95 % intervals of the estimated fields.
    correlation: {"names": [...], "matrix": [[...]]} of the dynamic-stage estimates.
    fit: metrics and stage records (JSON-ready; written under "fit" in params.json).
    warnings: what the user should know (identifiability, a failed stage, ...).
    status: the verdict, "ok", "warning" or "failed" (failed: do not use these parameters).
    reasons: why the status is not ok (one sentence each; empty when ok).
    held: {name: {"value", "prior_std", "source"}} parameters the logs could not identify,
      held at their prior.
    conditional_on: the parameters the intervals are conditional on (fixed by the user, or
      held without propagating their uncertainty); empty when every uncertainty is carried.
    """

    params: PlantParams
    std_errors: dict
    intervals: dict
    correlation: dict
    fit: dict
    warnings: list
    initial: PlantParams
    static: StaticResult | None
    logs: list
    windows: list
    provenance: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict)  # arrays for the report (not saved)
    status: str = "ok"
    reasons: list = field(default_factory=list)
    held: dict = field(default_factory=dict)
    conditional_on: list = field(default_factory=list)

    def document(self) -> dict:
        """The params.json document: the full parameter set, std_errors, the verdict
        (``status``, ``reasons``), the selected ``model`` block (valve order), fit,
        provenance. Stages that take params (``run_tuning``, ``check_params_status``) take
        it in memory as they take the file, model block included."""
        # strict JSON: an interval or a fit statistic that is not finite becomes null
        clean = functools.partial(jsonfiles.to_jsonable, nonfinite_as_null=True)
        return plant_files.params_document(
            self.params, std_errors=clean(self.std_errors), status=self.status,
            model=clean(self.fit.get("model", {})), reasons=list(self.reasons),
            intervals_95=clean(self.intervals), held=clean(self.held),
            conditional_on=list(self.conditional_on), fit=clean(self.fit),
            provenance=clean(self.provenance))

    def save(self, path) -> None:
        """Write params.json (atomic): :meth:`document`."""
        jsonfiles.write_atomic(path, jsonfiles.dumps(self.document()))

    def __str__(self) -> str:
        """The verdict, the estimates with their errors and intervals, what was held and
        why, and the warnings: what ``hydroarc identify`` prints."""
        lines = [f"identification of {len(self.logs)} log(s): {self.status}"]
        lines += [f"  {r}" for r in self.reasons]
        if self.std_errors:
            lines.append(f"{'parameter':>12s} {'value':>12s} {'std. error':>11s}   95 % interval")
            for name, se in self.std_errors.items():
                v = float(getattr(self.params, name))
                lo, hi = self.intervals.get(name, (float("nan"), float("nan")))
                lines.append(f"{name:>12s} {v:12.5g} {se:11.3g}   [{lo:.5g}, {hi:.5g}]")
        for name, h in self.held.items():
            lines.append(f"{name:>12s} {h['value']:12.5g}   held ({h.get('why', 'held')}): no "
                         f"estimate, prior std {h['prior_std']:.3g}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def __repr__(self) -> str:
        return (f"IdentificationResult(status={self.status!r}, logs={len(self.logs)}, "
                f"estimated={sorted(self.std_errors)}, held={sorted(self.held)})")

    def write_report(self, out_dir) -> Path:
        """report.md and its figures in ``out_dir``; returns the report path."""
        from .report import write_report

        return write_report(self, out_dir)
