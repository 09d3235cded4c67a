"""CSV log loader: format, units, metadata, and an error naming file/line/column for each
kind of bad input; a bad file in a batch stops `hydroarc identify` before anything is written."""

import numpy as np
import pytest

from hydroarc_jax import PlantParams
from hydroarc.cli import main
from hydroarc_jax.errors import InputError
from identification.logs import LoadOptions, load_log, load_logs, log_to_csv, parse_column_map

N = 200


def _write(tmp_path, text, name="run.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(n=N, dt=0.001, x0=0.05, v=0.05, p1=1.0e6, p2=1.9e6, u=1.0):
    t = np.arange(n) * dt
    return t, x0 + v * t, np.full(n, p1), np.full(n, p2), np.full(n, u)


def _csv(header="t,x,p1,p2,u", rows=None, meta="", edit=None):
    t, x, p1, p2, u = rows if rows is not None else _rows()
    lines = [",".join(repr(float(c)) for c in row) for row in zip(t, x, p1, p2, u)]
    if edit:
        for i, line in edit.items():
            lines[i] = line
    return meta + header + "\n" + "\n".join(lines) + "\n"


def test_si_log_loads_with_metadata_and_comments(tmp_path):
    text = "# payload_kg: 45\n# rig: test bench\n# a comment without a key\n" + _csv()
    text = text.replace("\n0.002,", "\n# mid-file comment\n0.002,", 1)
    lg = load_log(_write(tmp_path, text))
    assert len(lg) == N
    assert lg.metadata["payload_kg"] == 45.0 and lg.metadata["rig"] == "test bench"
    ctx = lg.context(PlantParams())
    assert ctx["payload_kg"] == 45.0 and ctx["Ps"] == PlantParams().Ps
    np.testing.assert_allclose(lg.Ts, 1e-3)


@pytest.mark.parametrize("unit_t,ft,unit_x,fx,unit_p,fp", [
    ("ms", 1e-3, "mm", 1e-3, "bar", 1e5),
    ("s", 1.0, "m", 1.0, "MPa", 1e6),
    ("s", 1.0, "mm", 1e-3, "psi", 6894.757293168361),
    ("ms", 1e-3, "m", 1.0, "kPa", 1e3),
])
def test_units_are_converted_to_si(tmp_path, unit_t, ft, unit_x, fx, unit_p, fp):
    t, x, p1, p2, u = _rows()
    rows = (t / ft, x / fx, p1 / fp, p2 / fp, u)
    header = f"t[{unit_t}],x[{unit_x}],p1[{unit_p}],p2[{unit_p}],u[V]"
    lg = load_log(_write(tmp_path, _csv(header, rows)))
    np.testing.assert_allclose(lg.t, t, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(lg.x, x, rtol=1e-12)
    np.testing.assert_allclose(lg.p1, p1, rtol=1e-12)


def test_optional_columns_and_velocity_unit(tmp_path):
    t, x, p1, p2, u = _rows()
    lines = ["t,x,p1,p2,u,v[mm/s],ps[bar],temp"]
    lines += [f"{a},{b},{c},{d},{e},50.0,69.0,40" for a, b, c, d, e in zip(t, x, p1, p2, u)]
    lg = load_log(_write(tmp_path, "\n".join(lines) + "\n"))
    np.testing.assert_allclose(lg.v, 0.05)
    assert lg.context(PlantParams(Ps=1e7))["Ps"] == pytest.approx(6.9e6)  # the column wins


def test_column_map(tmp_path):
    p = _write(tmp_path, _csv(header="time,pos,p1,p2,cmd"))
    with pytest.raises(InputError, match="missing required column"):
        load_log(p)
    lg = load_log(p, column_map=parse_column_map("time=t, pos=x,cmd=u"))
    assert len(lg) == N
    with pytest.raises(InputError, match="unknown column 'y'"):
        parse_column_map("pos=y")


def test_round_trip_through_the_writer(tmp_path):
    lg = load_log(_write(tmp_path, _csv()))
    lg.metadata["synthetic"] = True
    back = load_log(_write(tmp_path, log_to_csv(lg), "back.csv"))
    assert back.metadata["synthetic"] is True
    np.testing.assert_allclose(back.x, lg.x, atol=1e-7)
    np.testing.assert_allclose(back.p1, lg.p1, atol=10.0)


# Each bad input: (how to make the text, message fragment, line, field fragment)
BAD = [
    ("empty", lambda: "", "empty file", 1, None),
    ("comments only", lambda: "# payload_kg: 1\n# nothing else\n", "no header", 1, None),
    ("missing column", lambda: _csv(header="t,x,p1,u").replace(",1.0\n", "\n"),
     "missing required column", 1, "p2"),
    ("unknown unit", lambda: _csv(header="t[min],x,p1,p2,u"), "unknown unit 'min'", 1, "t[min]"),
    ("non-numeric", lambda: _csv(edit={10: "0.01,0.0505,abc,1900000.0,1.0"}), "not a number: 'abc'",
     12, "p1"),
    ("nan", lambda: _csv(edit={5: "0.005,nan,1000000.0,1900000.0,1.0"}), "not a finite", 7, "x"),
    ("inf", lambda: _csv(edit={5: "0.005,0.05,1000000.0,inf,1.0"}), "not a finite", 7, "p2"),
    ("time goes back", lambda: _csv(edit={50: "0.0485,0.0525,1000000.0,1900000.0,1.0"}),
     "time does not increase", 52, "t"),
    ("irregular", lambda: _csv(edit={100: "0.1003,0.055,1000000.0,1900000.0,1.0"}),
     "irregular sampling", 102, "t"),
    ("too few", lambda: _csv(rows=_rows(n=20)), "too few samples: 20", 21, None),
    ("ragged row", lambda: _csv(edit={3: "0.003,0.05,1000000.0"}), "expected 5 cells", 5, None),
    ("pressure far below 0", lambda: _csv(edit={30: "0.03,0.0515,-2000000.0,1900000.0,1.0"}),
     "far below 0", 32, "p1"),
    ("pressure above supply", lambda: _csv(edit={30: "0.03,0.0515,1000000.0,19000000.0,1.0"}),
     "above 1.5 x supply", 32, "p2"),
    ("outside the stroke", lambda: _csv(edit={30: "0.03,0.5,1000000.0,1900000.0,1.0"}),
     "outside the stroke", 32, "x"),
    ("duplicate column", lambda: _csv(header="t,x,p1,p2,x").replace(",1.0\n", ",0.05\n"),
     "appears twice", 1, "x"),
]


@pytest.mark.parametrize("make,msg,line,field", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_names_file_line_and_column(tmp_path, make, msg, line, field):
    p = _write(tmp_path, make())
    with pytest.raises(InputError) as e:
        load_log(p)
    err = e.value
    assert msg in str(err)
    assert str(p) in str(err)
    assert err.line == line, str(err)
    if field is not None:
        assert field in err.field


def test_irregular_sampling_tolerance_is_an_option(tmp_path):
    p = _write(tmp_path, _csv(edit={100: "0.1003,0.055,1000000.0,1900000.0,1.0"}))
    lg = load_log(p, options=LoadOptions(dt_tolerance=0.5))
    assert len(lg) == N


def test_missing_file_and_empty_folder(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_logs([tmp_path / "nope.csv"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no \\*.csv"):
        load_logs([tmp_path / "empty"])


def test_bad_file_in_batch_writes_nothing(tmp_path, capsys):
    good = _write(tmp_path, _csv(), "good.csv")
    bad = _write(tmp_path, _csv(edit={10: "0.01,0.0505,abc,1900000.0,1.0"}), "bad.csv")
    out = tmp_path / "params.json"
    rc = main(["identify", str(good), str(bad), "--out", str(out), "--report", str(tmp_path / "rep")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "bad.csv, line 12, field 'p1'" in err and "not a number" in err
    assert not out.exists() and not (tmp_path / "rep").exists()


def test_fix_of_unknown_name_lists_valid_names(tmp_path, capsys):
    good = _write(tmp_path, _csv(), "good.csv")
    rc = main(["identify", str(good), "--out", str(tmp_path / "p.json"), "--fix", "betae=2e8"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'betae'" in err and "beta_e" in err and "kq1" in err
    rc = main(["identify", str(good), "--out", str(tmp_path / "p.json"), "--fix", "beta_e=abc"])
    assert rc == 2 and "not a number" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()
