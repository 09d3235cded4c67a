"""Gradient tuning, gain sweeps and export of controller gains (see issue 4)."""

from .export import build_export, export_gains, render  # noqa: E402  (hydroarc export)
from .sweep import SweepResult, evaluate_points, grid_points, sweep_grid  # noqa: E402  (sweep)
from .tune import TuneResult, tune, write_outputs  # noqa: E402  (hydroarc tune)
from .validate import ValidationReport, validate  # noqa: E402  (the validation gate)
