"""Unit slips and absurd metadata are refused at load time, before any fit: an InputError
naming the file, the column (and line) and the likely cause with the fix; and `hydroarc
identify` exits 2 on them with nothing written. Correct logs of the same motion load."""

import numpy as np
import pytest

from hydroarc.cli import main
from hydroarc_jax.errors import InputError
from identification.logs import LoadOptions, Log, load_log

N = 1000
PSI = 6894.757293168361


def _motion():
    """A moving run in SI: 1 kHz, x 50 -> 100 mm, chambers at 15 / 29 bar, 1.5 V."""
    t = np.arange(N) * 1e-3
    return {"t": t, "x": 0.05 + 0.05 * t, "p1": 15e5 + 1e5 * np.sin(3 * t),
            "p2": 29e5 + 0 * t, "u": np.full(N, 1.5)}


def _write(tmp_path, header, scale=None, meta="", name="run.csv", extra=None):
    """The motion written under ``header`` with each column multiplied by ``scale[c]``."""
    data = _motion()
    if extra:
        data.update(extra)
    scale = scale or {}
    names = [h.split("[")[0] for h in header.split(",")]
    cols = [data[c] * scale.get(c, 1.0) for c in names]
    lines = [",".join(f"{v:.10g}" for v in row) for row in zip(*cols)]
    p = tmp_path / name
    p.write_text(meta + header + "\n" + "\n".join(lines) + "\n")
    return p


def test_the_motion_loads_in_any_correct_unit(tmp_path):
    for i, (header, scale) in enumerate([
            ("t,x,p1,p2,u", {}),
            ("t[ms],x[mm],p1[bar],p2[bar],u[V]", {"t": 1e3, "x": 1e3, "p1": 1e-5, "p2": 1e-5}),
            ("t[s],x[m],p1[MPa],p2[MPa],u[mV]", {"p1": 1e-6, "p2": 1e-6, "u": 1e3}),
            ("t,x[mm],p1[psi],p2[psi],u", {"x": 1e3, "p1": 1 / PSI, "p2": 1 / PSI})]):
        lg = load_log(_write(tmp_path, header, scale, name=f"ok{i}.csv"))
        np.testing.assert_allclose(lg.p1, _motion()["p1"], rtol=1e-9)
        np.testing.assert_allclose(lg.x, _motion()["x"], rtol=1e-9)


def test_a_blocked_rod_is_not_a_unit_slip(tmp_path):
    """x constant in metres while the valve is open (a bulk-modulus test against a stop):
    a tiny position range alone is not an error when no other unit explains it."""
    lg = load_log(_write(tmp_path, "t,x,p1,p2,u", extra={"x": np.full(N, 0.1)}))
    assert np.ptp(lg.x) == 0


# (header, scale applied to the SI motion, extra, metadata, message fragments, field, line)
SLIPS = {
    "mm logged as m": ("t,x[m],p1,p2,u", {"x": 1e3}, None, "",
                       ["outside the stroke", "is the column in mm", "write x[mm]"], "x[m]", N + 1),
    "mm under a plain name": ("t,x,p1,p2,u", {"x": 1e3}, None, "",
                              ["outside the stroke", "write x[mm]"], "x", N + 1),
    "m logged as mm": ("t,x[mm],p1,p2,u", {}, None, "",
                       ["spans only", "look like m", "write x[m]"], "x[mm]", N + 1),
    "bar under plain names": ("t,x,p1,p2,u", {"p1": 1e-5, "p2": 1e-5}, None, "",
                              ["p1 peaks at", "Pa while the command moves the rod",
                               "is the column in bar", "write p1[bar]"], "p1", None),
    "bar declared Pa": ("t,x,p1[Pa],p2[Pa],u", {"p1": 1e-5, "p2": 1e-5}, None, "",
                        ["p1 peaks at", "write p1[bar]"], "p1[Pa]", None),
    "MPa under a plain name": ("t,x,p1,p2,u", {"p2": 1e-6}, None, "",
                               ["p2 peaks at", "write p2[MPa]"], "p2", None),
    "kPa declared bar": ("t,x,p1[bar],p2[bar],u", {"p1": 1e-3, "p2": 1e-3}, None, "",
                         ["above 1.5 x supply", "write p1[kPa]"], "p1[bar]", None),
    "psi declared bar": ("t,x,p1,p2[bar],u", {"p2": 1 / PSI}, None, "",
                         ["above 1.5 x supply", "p2[psi]"], "p2[bar]", None),
    "ms declared s": ("t[s],x,p1,p2,u", {"t": 1e3}, None, "",
                      ["median sample interval 1 s", "time looks like milliseconds", "write t[ms]"],
                      "t[s]", 3),
    "ms under a plain name": ("t,x,p1,p2,u", {"t": 1e3}, None, "",
                              ["time looks like milliseconds", "write t[ms]"], "t", 3),
    "s declared ms": ("t[ms],x,p1,p2,u", {}, None, "",
                      ["time looks like seconds", "write t[s]"], "t[ms]", 3),
    "mV under V": ("t,x,p1,p2,u[V]", {"u": 1e3}, None, "",
                   ["beyond 1.5 x the valve limit", "write u[mV]"], "u[V]", None),
    "mm/s under m/s": ("t,x,p1,p2,u,v", {"v": 1e3}, {"v": np.full(N, 0.05)}, "",
                       ["faster than", "write v[mm/s]"], "v", None),
    "supply column in bar": ("t,x,p1,p2,u,ps", {"ps": 1e-5}, {"ps": np.full(N, 69e5)}, "",
                             ["supply pressure averages 69 Pa", "write ps[bar]"], "ps", 2),
}


@pytest.mark.parametrize("header,scale,extra,meta,frags,field,line", SLIPS.values(), ids=SLIPS.keys())
def test_unit_slip_names_file_column_and_cause(tmp_path, header, scale, extra, meta, frags, field, line):
    p = _write(tmp_path, header, scale, meta, extra=extra)
    with pytest.raises(InputError) as e:
        load_log(p)
    msg = str(e.value)
    assert str(p) in msg
    for f in frags:
        assert f in msg, msg
    assert e.value.field == field, msg
    if line is not None:
        assert e.value.line == line, msg
    else:
        assert e.value.line is not None


METADATA = {
    "payload 1e6 kg": ("# payload_kg: 1e6\n", ["payload_kg = 1e+06 kg", "physical range"], "payload_kg", 1),
    "negative payload": ("# rig: a\n# payload_kg: -3\n", ["payload_kg must be a number >= 0"], "payload_kg", 2),
    "payload not a number": ("# payload_kg: heavy\n", ["must be a number"], "payload_kg", 1),
    "supply 69 Pa": ("# supply_pressure: 69\n", ["outside the physical range", "is it in bar or MPa",
                                                 "supply_bar"], "supply_pressure", 1),
    "supply 6.9e9 Pa": ("# Ps: 6.9e9\n", ["outside the physical range"], "Ps", 1),
    "supply in an unknown unit": ("# supply: 69 atm\n", ["must be a pressure"], "supply", 1),
    "two supplies": ("# ps_bar: 69\n# supply_pressure: 100 bar\n", ["two supply pressures"],
                     "supply_pressure", 2),
    "repeated key": ("# payload_kg: 10\n# rig: a\n# payload_kg: 12\n",
                     ["'payload_kg' appears twice (lines 1 and 3)"], "payload_kg", 3),
}


@pytest.mark.parametrize("meta,frags,field,line", METADATA.values(), ids=METADATA.keys())
def test_metadata_outside_physical_ranges(tmp_path, meta, frags, field, line):
    p = _write(tmp_path, "t,x,p1,p2,u", meta=meta)
    with pytest.raises(InputError) as e:
        load_log(p)
    msg = str(e.value)
    assert str(p) in msg and e.value.field == field and e.value.line == line, msg
    for f in frags:
        assert f in msg, msg


def test_a_supply_description_is_not_a_pressure(tmp_path):
    lg = load_log(_write(tmp_path, "t,x,p1,p2,u", meta="# supply: HPU 3 (Bosch)\n"))
    assert "supply_Pa" not in lg.metadata and lg.metadata["supply"] == "HPU 3 (Bosch)"


def test_supply_from_metadata_is_used(tmp_path):
    from hydroarc_jax import PlantParams
    lg = load_log(_write(tmp_path, "t,x,p1,p2,u", meta="# supply_bar: 100\n"))
    assert lg.metadata["supply_Pa"] == pytest.approx(1e7)
    assert lg.context(PlantParams())["Ps"] == pytest.approx(1e7)
    lg = load_log(_write(tmp_path, "t,x,p1,p2,u", meta="# Ps: 21 MPa\n", name="b.csv"))
    assert lg.context(PlantParams())["Ps"] == pytest.approx(2.1e7)
    # the supply bounds the pressures: 40 bar chambers are above 1.5 x a 20 bar supply
    with pytest.raises(InputError, match="above 1.5 x supply"):
        load_log(_write(tmp_path, "t,x,p1,p2,u", meta="# supply_bar: 20\n", name="c.csv",
                        extra={"p2": np.full(N, 40e5)}))


def test_plausibility_can_be_turned_off(tmp_path):
    p = _write(tmp_path, "t,x,p1,p2,u", {"p1": 1e-5, "p2": 1e-5}, meta="# payload_kg: 5000\n")
    lg = load_log(p, options=LoadOptions(plausibility=False))
    assert lg.metadata["payload_kg"] == 5000.0
    # the bounds are options too: a heavier rig sets its own
    q = _write(tmp_path, "t,x,p1,p2,u", meta="# payload_kg: 5000\n", name="heavy.csv")
    with pytest.raises(InputError, match="payload_kg"):
        load_log(q)
    assert load_log(q, options=LoadOptions(payload_max_kg=1e4)).metadata["payload_kg"] == 5000.0


def test_unit_slip_in_from_arrays():
    m = _motion()
    with pytest.raises(InputError, match=r"time looks like milliseconds") as e:
        Log.from_arrays(m["t"] * 1e3, m["x"], m["p1"], m["p2"], m["u"], name="rig.npz")
    assert e.value.field == "t" and "rig.npz" in str(e.value)
    lg = Log.from_arrays(m["t"] * 1e3, m["x"], m["p1"], m["p2"], m["u"], units={"t": "ms"})
    np.testing.assert_allclose(lg.t, m["t"])
    with pytest.raises(InputError, match="payload_kg"):
        Log.from_arrays(m["t"], m["x"], m["p1"], m["p2"], m["u"], metadata={"payload_kg": 1e6})


def test_identify_exits_2_on_a_unit_slip_and_writes_nothing(tmp_path, capsys):
    good = _write(tmp_path, "t,x,p1,p2,u", name="good.csv")
    bad = _write(tmp_path, "t,x,p1,p2,u", {"p1": 1e-5, "p2": 1e-5}, name="bar.csv")
    out, rep = tmp_path / "params.json", tmp_path / "rep"
    rc = main(["identify", str(good), str(bad), "--out", str(out), "--report", str(rep)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "bar.csv" in err and "field 'p1'" in err and "write p1[bar]" in err
    assert not out.exists() and not rep.exists()
