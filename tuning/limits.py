"""The limits a tuning run is held to (:class:`Limits`), the constraints' numbers.

A plain frozen dataclass with no JAX import: the CLI builds it from ``--limits`` and prints
its defaults in ``hydroarc tune --help`` without starting JAX. What the limits constrain and
how is :mod:`tuning.constraints`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace


@dataclass(frozen=True)
class Limits:
    """Training limits. ``None`` switches a limit off.

    Absolute (every hold window): ``hold_u_std_V``, ``hold_p1_pp_MPa``, ``hold_p2_pp_MPa``,
    and the oscillation flag (``hold_osc_amp_V`` and ``hold_osc_floor_ratio``: flagged when
    the dominant amplitude exceeds both). Relative to the initial gains on the same training
    cell: ``chatter_ratio`` (du_rms), ``saturation_increase`` (share, absolute increase),
    ``error_ratio`` and ``error_abs_m`` (settled max and RMS error <= ratio x initial +
    abs). ``force_margin``: a move is feasible (error constraints) when its force demand is
    at most this share of what the cylinder delivers.

    The defaults are the bundled acceptance spec's limits with a training margin
    (:meth:`from_acceptance`): 90 % of the absolute ones, half the relative tolerances.
    """

    hold_u_std_V: float | None = 0.36
    hold_p1_pp_MPa: float | None = None
    hold_p2_pp_MPa: float | None = 0.9
    hold_osc_amp_V: float | None = 0.135
    hold_osc_floor_ratio: float = 5.4
    chatter_ratio: float | None = 1.05
    saturation_increase: float | None = 0.0025
    error_ratio: float | None = 1.025
    error_abs_m: float = 5.0e-5
    force_margin: float = 0.9

    def to_dict(self) -> dict:
        return asdict(self)

    def with_(self, **kw) -> "Limits":
        return replace(self, **kw)

    @staticmethod
    def none() -> "Limits":
        """No constraint at all (the penalty loss of earlier releases)."""
        return Limits(None, None, None, None, 6.0, None, None, None)

    @staticmethod
    def from_acceptance(spec, margin_abs: float = 0.9, margin_rel: float = 0.5) -> "Limits":
        """Training limits from an :class:`tuning.acceptance.AcceptanceSpec`: the absolute
        standstill limits times ``margin_abs``; the relative tolerances (chatter ratio above
        1, saturation increase, error tolerances) times ``margin_rel``."""
        st, tr = spec.standstill, spec.tracking
        r = lambda v: None if v is None else float(f"{v:.12g}")  # 0.9 * 0.4 -> 0.36 exactly
        mpa = lambda pa: None if pa is None else r(margin_abs * pa / 1e6)
        lim = Limits(
            hold_u_std_V=None if st.hold_u_std_max_V is None else margin_abs * st.hold_u_std_max_V,
            hold_p1_pp_MPa=mpa(st.hold_p1_pp_max_Pa),
            hold_p2_pp_MPa=mpa(st.hold_p2_pp_max_Pa),
            hold_osc_amp_V=margin_abs * st.osc_amp_min_V,
            hold_osc_floor_ratio=margin_abs * st.osc_floor_ratio_min,
            chatter_ratio=1.0 + margin_rel * (spec.du_rms_max_ratio - 1.0)
            if spec.du_rms_max_ratio > 1.0 else spec.du_rms_max_ratio,
            saturation_increase=margin_rel * spec.saturation_max_increase,
            error_ratio=1.0 + margin_rel * min(tr.max_error_rel_tol, tr.rms_error_rel_tol),
            error_abs_m=margin_rel * tr.abs_tol_m,
            force_margin=spec.force_margin,
        )
        return replace(lim, **{k: r(v) if isinstance(v, float) else v
                               for k, v in asdict(lim).items()})
