"""Replay of a logged closed-loop run (``hydroarc replay``): the check a commissioning
engineer trusts.

The run's desired position (column ``xd``) drives the controller with the given gains on
the identified plant, from the run's measured first state, with no restart and no state
correction (a free run, unlike identification's multiple shooting, which restarts the
simulation from the measurements every 0.5 s). The simulated position, chamber pressures
and valve command are compared with the logged ones: NRMSE % per channel, RMS error in SI.

    from hydroarc.replay import replay
    res = replay(log, params, gains, "arc1")
    print(res)                    # NRMSE % of x, p1, p2, u
    res.figure().savefig("replay.png")

The controller runs with its nominal model built from ``controller_params`` (default: the
plant it is replayed on, which is how a controller designed on the identified plant runs on
the machine); the sensors are exact (the replay predicts the plant, not the noise).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hydroarc_jax.errors import InputError
from hydroarc_jax.params import PlantParams, SensorParams
from hydroarc_jax.plant import PlantConfig

#: Channels of the replay fit: (name, log attribute, simulated series column, unit, scale for
#: figures).
CHANNELS = (("x", "x", "x", "mm", 1e3), ("p1", "p1", "p1", "bar", 1e-5),
            ("p2", "p2", "p2", "bar", 1e-5), ("u", "u", "u_V", "V", 1.0))


@dataclass
class ReplayResult:
    """What :func:`replay` returns.

    nrmse_pct: {channel: 100 x RMS(simulated - logged) / std(logged)} for x, p1, p2, u
      (0: a perfect replay; 100: no better than the logged mean).
    rms: {channel: RMS error in SI (m, Pa, V)}.
    t, simulated, logged: the time axis and the (T,) series per channel (SI).
    xd: the desired position that drove the controller.
    diverged: the simulation left the physical state space (the fit is then meaningless).
    """

    log_name: str
    controller: str
    nrmse_pct: dict
    rms: dict
    t: np.ndarray
    xd: np.ndarray
    simulated: dict
    logged: dict
    diverged: bool = False
    notes: list = field(default_factory=list)

    def __str__(self) -> str:
        head = f"replay of {self.log_name} ({self.controller}, free run, {self.t.size} samples)"
        if self.diverged:
            head += ": DIVERGED"
        rows = [f"  {c:>3s}: NRMSE {self.nrmse_pct[c]:7.2f} %   RMS {self.rms[c]:.4g} {u}"
                for c, u in (("x", "m"), ("p1", "Pa"), ("p2", "Pa"), ("u", "V"))]
        return "\n".join([head, *rows, *[f"  note: {n}" for n in self.notes]])

    def to_dict(self) -> dict:
        return {"log": self.log_name, "controller": self.controller, "samples": int(self.t.size),
                "nrmse_pct": dict(self.nrmse_pct), "rms_si": dict(self.rms),
                "diverged": bool(self.diverged), "notes": list(self.notes),
                "definition": "NRMSE % = 100 RMS(simulated - logged) / std(logged), free run "
                              "from the logged first state (no restarts)"}

    def figure(self):
        """Logged against replayed: position (with the desired one), pressures, command."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(9, 8))
        axes = fig.subplots(4, 1, sharex=True)
        for ax, (c, _, _, unit, scale) in zip(axes, CHANNELS):
            ax.plot(self.t, self.logged[c] * scale, color="0.55", lw=0.8, label="logged")
            ax.plot(self.t, self.simulated[c] * scale, color="C0", lw=0.9, label="replayed")
            if c == "x":
                ax.plot(self.t, self.xd * scale, color="C3", lw=0.7, ls="--", label="desired")
            ax.set_ylabel(f"{c} [{unit}]")
            ax.set_title(f"{c}: NRMSE {self.nrmse_pct[c]:.2f} %", fontsize=9)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8, loc="best")
        axes[-1].set_xlabel("t [s]")
        fig.suptitle(f"replay of {self.log_name} ({self.controller}, free run)", fontsize=10)
        fig.tight_layout()
        return fig


def nrmse_pct(sim: np.ndarray, meas: np.ndarray) -> tuple[float, float]:
    """(100 RMS(sim - meas) / std(meas), RMS(sim - meas)); inf when the logged channel is
    constant (nothing to fit against) or the simulation is not finite."""
    with np.errstate(invalid="ignore", over="ignore"):
        e = np.asarray(sim) - np.asarray(meas)
        r = float(np.sqrt(np.mean(e * e)))
    sd = float(np.std(meas))
    if not np.isfinite(r):
        return float("inf"), float("inf")
    return (100.0 * r / sd if sd > 0 else float("inf")), r


def replay(log, params: PlantParams, gains, controller: str = "arc1", *,
           controller_params: PlantParams | None = None,
           config: PlantConfig = PlantConfig()) -> ReplayResult:
    """Re-simulate a logged closed-loop run on ``params`` (payload and supply from the log's
    metadata, else the file's) under ``controller`` with ``gains``, and fit it.

    ``log`` needs the desired position ``xd`` (a column ``xd``, e.g. ``xd[mm]``); its sample
    interval is the control period. Raises InputError when it is missing.
    """
    import jax.numpy as jnp

    from hydroarc_jax.controllers import make_controller
    from hydroarc_jax.rollout import RECORD_COLUMNS, rollout_jit
    from identification.segments import measured_state

    if getattr(log, "xd", None) is None:
        raise InputError("the log has no desired-position column: replay needs xd (the "
                         "position command the controller tracked, e.g. a column xd[mm], or map "
                         "yours with --columns NAME=xd)", log.path, field="xd")
    ctx = log.context(params)
    truth = params._replace(payload_kg=float(ctx["payload_kg"]), Ps=float(ctx["Ps"]),
                            Pr=float(ctx["Pr"]))
    model = (controller_params if controller_params is not None else params)._replace(
        payload_kg=float(ctx["payload_kg"]))
    Ts = float(log.Ts)
    ctrl = make_controller(controller, gains.as_arrays(), model, Ts=Ts)
    # The first state from local fits over the first samples (one sample's sensor noise
    # would start the free run off by it); the spool at rest on the first command.
    x0, v0, p10, p20 = measured_state(log, 0)
    xv0 = float(np.clip(log.u[0], -truth.u_max, truth.u_max))
    s0 = jnp.array([x0, v0, p10, p20, xv0, 0.0], dtype=float)
    n = len(log)
    series, metrics = rollout_jit(ctrl, truth, s0, jnp.asarray(log.xd), jnp.zeros((n, 4)),
                                  SensorParams.ideal(), config, record=True,
                                  hold=(np.inf, np.inf))
    series = np.asarray(series)
    col = {c: i for i, c in enumerate(RECORD_COLUMNS)}
    sim = {c: series[:, col[sc]] for c, _, sc, _, _ in CHANNELS}
    logged = {c: np.asarray(getattr(log, a)) for c, a, _, _, _ in CHANNELS}
    fits = {c: nrmse_pct(sim[c], logged[c]) for c in sim}
    notes = []
    if abs(float(np.median(np.diff(log.t))) - 1e-3) > 1e-9:
        notes.append(f"the log's sample interval {Ts * 1e3:.4g} ms is used as the control period")
    return ReplayResult(log_name=log.name, controller=controller,
                        nrmse_pct={c: f[0] for c, f in fits.items()},
                        rms={c: f[1] for c, f in fits.items()}, t=np.asarray(log.t) - log.t[0],
                        xd=np.asarray(log.xd), simulated=sim, logged=logged,
                        diverged=bool(metrics.diverged), notes=notes)
