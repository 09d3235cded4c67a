"""Experiments as data: the bundled ones (data/experiments.json) are bit for bit the code
they replaced; a user's moves, sine or CSV resolve wherever an experiment is named, with
hold windows that follow from the moves."""

import json

import numpy as np
import pytest

from hydroarc_jax.errors import InputError
from hydroarc_jax.experiments import (
    EXPERIMENT_NAMES,
    experiment_order,
    get_experiment,
    is_experiment,
)
from hydroarc_jax.reference import trapezoid


def _old(name, Ts, duration=None):
    """The trajectories as the code computed them before they became data (verbatim)."""
    n = int(round((duration or (16.0 if name == "sine" else 4.0)) / Ts))
    t = np.arange(n) * Ts
    if name == "slow-p2p":
        return trapezoid(t, 0.05, 0.25, 0.1, 0.2, 0.2)
    if name == "fast-p2p":
        return trapezoid(t, 0.05, 0.25, 0.3, 1.5, 0.2)
    return 0.15 + 0.08 * np.sin(np.pi * t / 2.0)


@pytest.mark.parametrize("name", EXPERIMENT_NAMES)
@pytest.mark.parametrize("Ts", [1e-3, 5e-4, 2e-3])
def test_bundled_experiments_are_bit_identical_to_the_old_code(name, Ts):
    e = get_experiment(name)
    assert np.array_equal(e.x_ref(Ts), _old(name, Ts))
    assert np.array_equal(e.x_ref(Ts, 1.5), _old(name, Ts, 1.5))


def test_bundled_hold_windows_are_the_documented_ones():
    assert get_experiment("fast-p2p").hold_window() == pytest.approx((1.5666666666666667, 4.0))
    assert get_experiment("slow-p2p").hold_window() == pytest.approx((3.2, 4.0))
    assert get_experiment("sine").hold_window() is None


def _write(tmp_path, *exps):
    f = tmp_path / "my.json"
    f.write_text(json.dumps({"format": "hydroarc.experiments", "version": 1,
                             "experiments": list(exps)}))
    return f


CYCLE = {"name": "press-cycle", "kind": "moves", "x0": 0.02, "t_start": 0.2,
         "moves": [{"to": 0.25, "v_max": 0.2, "a_max": 1.0, "dwell_s": 1.0},
                   {"to": 0.05, "v_max": 0.3, "a_max": 1.5, "dwell_s": 2.0}]}


def test_moves_are_trapezoids_one_after_another_and_the_hold_follows(tmp_path):
    f = _write(tmp_path, CYCLE, {"name": "wave", "kind": "sine", "offset": 0.1,
                                 "amplitude": 0.05, "period": 2.0, "duration": 4.0})
    e = get_experiment(f"{f}:press-cycle")
    t1 = 0.2 / 1.0 * 2 + (0.23 - 1.0 * 0.2**2) / 0.2  # accelerate, cruise, brake
    t2 = 0.3 / 1.5 * 2 + (0.2 - 1.5 * 0.2**2) / 0.3
    total = 0.2 + t1 + 1.0 + t2 + 2.0
    assert e.duration == pytest.approx(total)
    assert e.move_end() == pytest.approx(0.2 + t1 + 1.0 + t2)
    assert e.hold_window() == pytest.approx((0.2 + t1 + 1.0 + t2 + 0.5,
                                             round(total / 1e-3) * 1e-3))
    Ts = 1e-3
    x = e.x_ref(Ts)
    t = np.arange(x.size) * Ts
    ref = np.where(t < 0.2 + t1 + 1.0, trapezoid(t, 0.02, 0.25, 0.2, 1.0, 0.2),
                   trapezoid(t, 0.25, 0.05, 0.3, 1.5, 0.2 + t1 + 1.0))
    np.testing.assert_allclose(x, ref, atol=1e-15)
    w = get_experiment(f"{f}:wave")
    np.testing.assert_allclose(w.x_ref(Ts), 0.1 + 0.05 * np.sin(np.pi * np.arange(4000) * Ts),
                               atol=1e-15)
    assert is_experiment(f"{f}:wave") and not is_experiment("no-such")
    assert experiment_order("sine") < experiment_order(f"{f}:wave")


def test_a_csv_of_desired_position(tmp_path):
    f = tmp_path / "cycle.csv"
    f.write_text("time_s,x_m\n0,0.05\n1.0,0.05\n2.0,0.15\n3.5,0.15\n")
    e = get_experiment(str(f))
    assert e.duration == 3.5 and e.x0 == 0.05 and e.move_end() == 2.0
    assert e.hold_window() == pytest.approx((2.5, 3.5))
    x = e.x_ref(1e-3)
    assert x.size == 3500 and x[1500] == pytest.approx(0.10)


@pytest.mark.parametrize("bad,field", [
    ({"name": "a", "kind": "jump"}, "experiments[0].kind"),
    ({"name": "a:b", "kind": "moves", "x0": 0, "moves": [{"to": 1, "v_max": 1, "a_max": 1}]},
     "experiments[0].name"),
    ({**CYCLE, "moves": [{"to": 0.2, "v_max": -1, "a_max": 1}]}, "experiments[0].moves[0].v_max"),
    ({**CYCLE, "duration": 1.0}, "experiments[0].duration"),
    ({"name": "p", "kind": "p2p", "x0": 0, "x_end": 0.2, "v_max": 0.1, "a_max": 0.1,
      "duration": 1.0}, "experiments[0].duration"),
])
def test_bad_experiments_name_the_field(tmp_path, bad, field):
    f = _write(tmp_path, bad)
    with pytest.raises(InputError) as e:
        get_experiment(str(f))
    assert e.value.field == field, str(e.value)


@pytest.mark.parametrize("cmd", [["compare", "--experiments"], ["tune", "--experiments"],
                                 ["sweep", "--grid", "kp=10:20:2", "--experiments"]])
def test_every_command_resolves_user_experiment_names(tmp_path, cmd, capsys):
    """A missing experiment of a user's file is bad input (exit 2, naming it) in every
    command that takes experiments; nothing is written."""
    from hydroarc.cli import main

    f = _write(tmp_path, CYCLE)
    out = tmp_path / "out"
    assert main([*cmd, f"{f}:no-such", "--out", str(out)]) == 2
    assert "no-such" in capsys.readouterr().err
    assert not out.exists()
