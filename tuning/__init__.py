"""Gradient tuning, gain sweeps and export of controller gains (see issue 4)."""
