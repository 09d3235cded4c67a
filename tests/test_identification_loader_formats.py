"""Files real loggers write: each format feature loads to exactly the arrays of the same log
written in the plain bundled format (same digits, so the same doubles bit for bit), and the
reader (pandas) agrees with float() on any decimal token."""

import gzip

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydroarc_jax.errors import InputError
from identification.logs import LoadOptions, Log, load_log, parse_column_map

N = 400
COLS = ("t", "x", "p1", "p2", "u")


def _cells():
    """The reference log's cells as text: t s, x mm, p1/p2 bar, u V (the bundled format)."""
    rng = np.random.default_rng(7)
    t = np.arange(N) * 1e-3
    x = 20.0 + 100.0 * t + 0.3 * rng.standard_normal(N)
    p1 = 15.0 + 0.3 * rng.standard_normal(N)
    p2 = 29.0 + 0.3 * rng.standard_normal(N)
    u = 2.0 * np.sin(20 * t) + 0.5
    fmt = ("%.4f", "%.4f", "%.4f", "%.4f", "%.5f")
    return [[f % v for f, v in zip(fmt, row)] for row in zip(t, x, p1, p2, u)]


CELLS = _cells()
HEADER = ["t[s]", "x[mm]", "p1[bar]", "p2[bar]", "u[V]"]


def _text(header=HEADER, delim=",", decimal=".", quote=False, units_row=None, meta="",
          newline="\n", mid_comment=None):
    def cell(c):
        c = c.replace(".", decimal)
        return f'"{c}"' if quote else c
    lines = [delim.join(header)]
    if units_row is not None:
        lines.append(delim.join(units_row))
    for i, row in enumerate(CELLS):
        if mid_comment is not None and i == N // 2:
            lines.append(mid_comment)
        lines.append(delim.join(cell(c) for c in row))
    return meta + newline.join(lines) + newline


def _write(tmp_path, text, name="run.csv", encoding="utf-8"):
    p = tmp_path / name
    p.write_bytes(text.encode(encoding) if isinstance(text, str) else text)
    return p


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return load_log(_write(tmp_path_factory.mktemp("ref"), _text()))


def _same(lg, ref):
    for c in COLS:
        a, b = getattr(lg, c), getattr(ref, c)
        assert a.dtype == np.float64 and a.shape == b.shape
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), c


def test_reference_log_is_in_si(reference):
    assert len(reference) == N
    assert reference.x[0] == pytest.approx(float(CELLS[0][1]) * 1e-3)
    assert reference.p1[0] == pytest.approx(float(CELLS[0][2]) * 1e5)
    assert list(reference.lines[:2]) == [2, 3]


VARIANTS = {
    "semicolon, decimal comma": dict(delim=";", decimal=","),
    "tab, decimal comma": dict(delim="\t", decimal=","),
    "tab, decimal point": dict(delim="\t"),
    "semicolon, decimal point": dict(delim=";"),
    "quoted, comma": dict(quote=True),
    "quoted, semicolon, decimal comma": dict(delim=";", decimal=",", quote=True),
    "units row": dict(header=list(COLS), units_row=["s", "mm", "bar", "bar", "V"]),
    "bracketed units row, semicolon, decimal comma": dict(
        header=list(COLS), units_row=["[s]", "[mm]", "[bar]", "[bar]", "[V]"], delim=";", decimal=","),
    "CRLF line ends": dict(newline="\r\n"),
    "metadata and a comment mid-file": dict(meta="# payload_kg: 10\n# rig: bench 2\n",
                                            mid_comment="# valve re-zeroed here"),
}


@pytest.mark.parametrize("kw", VARIANTS.values(), ids=VARIANTS.keys())
def test_format_variant_equals_the_plain_log(tmp_path, reference, kw):
    lg = load_log(_write(tmp_path, _text(**kw)))
    _same(lg, reference)


def test_utf8_bom(tmp_path, reference):
    lg = load_log(_write(tmp_path, b"\xef\xbb\xbf" + _text().encode()))
    _same(lg, reference)
    lg = load_log(_write(tmp_path, b"\xef\xbb\xbf" + _text(delim=";", decimal=",").encode(), "b.csv"))
    _same(lg, reference)


def test_utf16_is_named(tmp_path):
    with pytest.raises(InputError, match="UTF-16"):
        load_log(_write(tmp_path, _text(), encoding="utf-16"))


def test_units_in_the_column_map(tmp_path, reference):
    text = _text(header=["time", "pos_mm", "pA", "pB", "cmd"], delim=";", decimal=",")
    p = _write(tmp_path, text)
    cmap = parse_column_map("time=t, pos_mm=x[mm],pA=p1[bar],pB=p2[bar],cmd=u[V]")
    assert cmap == {"time": "t", "pos_mm": "x[mm]", "pA": "p1[bar]", "pB": "p2[bar]", "cmd": "u[V]"}
    _same(load_log(p, column_map=cmap), reference)
    with pytest.raises(InputError, match="unknown unit 'furlong' for column 'x'"):
        parse_column_map("pos=x[furlong]")
    with pytest.raises(InputError, match="unknown column 'y'"):
        parse_column_map("pos=y[mm]")
    # a unit in the map and another in the header: named, not silently one of them
    p2 = _write(tmp_path, _text(header=["t[s]", "pos[mm]", "p1[bar]", "p2[bar]", "u[V]"]), "b.csv")
    with pytest.raises(InputError, match="two units") as e:
        load_log(p2, column_map=parse_column_map("pos=x[m]"))
    assert e.value.line == 1 and e.value.field == "pos[mm]"
    _same(load_log(p2, column_map=parse_column_map("pos=x")), reference)


def test_unit_spellings_and_other_units(tmp_path, reference):
    """Case-insensitive units, parentheses, and units the bundled format does not write."""
    t = [str(float(r[0]) * 1e3) for r in CELLS]  # ms
    rows = [[tm, r[1], r[2], r[3], r[4]] for tm, r in zip(t, CELLS)]
    text = "t (ms);x [MM];p1[BAR];p2(bar);u[v]\n" + "".join(";".join(r) + "\n" for r in rows)
    lg = load_log(_write(tmp_path, text))
    np.testing.assert_allclose(lg.t, reference.t, rtol=0, atol=1e-15)
    _same(Log(lg.path, reference.t, lg.x, lg.p1, lg.p2, lg.u), reference)


def test_long_comment_lines_load(tmp_path, reference):
    """Comment lines beyond the csv module's 131072-character field limit are comments."""
    long = "# " + "x" * 300_000
    text = long + "\n# payload_kg: 10\n" + _text(mid_comment=long + ", with; delimiters\t\"quotes")
    lg = load_log(_write(tmp_path, text))
    _same(lg, reference)
    assert lg.metadata["payload_kg"] == 10.0
    assert lg.lines[N // 2] == 3 + N // 2 + 2  # two metadata lines, header, the comment


def test_line_numbers_and_errors_name_the_line(tmp_path, reference):
    """A comment between the rows: same arrays, right line numbers; the first bad cell and a
    ragged row are named by line and column."""
    opt = LoadOptions()
    text = _text(meta="# a: 1\n", mid_comment="# here")
    lg = load_log(_write(tmp_path, text), options=opt)
    _same(lg, reference)
    assert lg.lines[0] == 3 and lg.lines[-1] == N + 3
    assert lg.lines[N // 2] == N // 2 + 4  # after the comment

    def spoil(text, i, cell):
        row = CELLS[i][:2] + [cell] + CELLS[i][3:]
        return text.replace("\n" + ",".join(CELLS[i]) + "\n", "\n" + ",".join(row) + "\n")

    bad = spoil(spoil(text, 300, "abc"), 350, "def")
    with pytest.raises(InputError, match="not a number: 'abc'") as e:
        load_log(_write(tmp_path, bad, "bad.csv"), options=opt)
    assert e.value.line == 300 + 4 and e.value.field == "p1[bar]"
    ragged = text.replace("\n" + ",".join(CELLS[390]) + "\n", "\n" + ",".join(CELLS[390][:3]) + "\n")
    with pytest.raises(InputError, match="expected 5 cells, found 3") as e:
        load_log(_write(tmp_path, ragged, "ragged.csv"), options=opt)
    assert e.value.line == 390 + 4


def test_slow_path_formats_equal_the_plain_log(tmp_path, reference):
    """What the fast parser hands on to np.loadtxt: exponents, blanks around cells, '+', a
    text column, a trailing delimiter; same values."""
    rows = []
    for r in CELLS:
        rows.append(f"{float(r[0]):.4e}, {r[1]} ,+{r[2]},{r[3]},{r[4]},ok,")
    text = "t[s],x[mm],p1[bar],p2[bar],u[V],status,\n" + "\n".join(rows) + "\n"
    lg = load_log(_write(tmp_path, text))
    for c in COLS:
        np.testing.assert_allclose(getattr(lg, c), getattr(reference, c), rtol=1e-15, atol=1e-18)


def test_quoted_text_cells_with_delimiters(tmp_path, reference):
    rows = [",".join(r) + ',"note, with a comma"' for r in CELLS]
    text = "t[s],x[mm],p1[bar],p2[bar],u[V],note\n" + "\n".join(rows) + "\n"
    _same(load_log(_write(tmp_path, text)), reference)


def test_delimiter_option_and_messages(tmp_path, reference):
    pipe = _text(delim="|")
    p = _write(tmp_path, pipe)
    with pytest.raises(InputError, match="is one cell") as e:
        load_log(p)
    assert "delimiter" in str(e.value) and e.value.line == 1
    _same(load_log(p, options=LoadOptions(delimiter="|")), reference)
    # semicolon header, but a missing column: the message says how the header was split
    text = _text(header=["t[s]", "x[mm]", "p1[bar]", "pB[bar]", "u[V]"], delim=";", decimal=",")
    with pytest.raises(InputError, match="delimiter ';'") as e:
        load_log(_write(tmp_path, text, "semi.csv"))
    assert "pB[bar]" in str(e.value) and "missing required column" in str(e.value)
    # decimal commas with a comma delimiter cannot be split
    text = _text(decimal=",")
    with pytest.raises(InputError, match="cannot tell the delimiter") as e:
        load_log(_write(tmp_path, text, "cc.csv"))
    assert "decimal comma" in str(e.value) and e.value.line == 2


def test_decimal_option(tmp_path, reference):
    text = _text(delim=";", decimal=",")
    _same(load_log(_write(tmp_path, text), options=LoadOptions(decimal=",")), reference)
    with pytest.raises(InputError, match="decimal comma needs"):
        load_log(_write(tmp_path, _text(), "b.csv"), options=LoadOptions(decimal=","))


def test_duplicate_metadata_key_names_both_lines(tmp_path):
    text = _text(meta="# payload_kg: 10\n# rig: bench\n# Payload_kg: 12\n")
    with pytest.raises(InputError) as e:
        load_log(_write(tmp_path, text))
    msg = str(e.value)
    assert "appears twice" in msg and "lines 1 and 3" in msg and str(tmp_path) in msg
    assert e.value.line == 3


def test_from_arrays_validates_like_a_file(reference):
    ref = reference
    lg = Log.from_arrays(ref.t, ref.x * 1e3, ref.p1 / 1e5, ref.p2 / 1e5, ref.u,
                         units={"x": "mm", "p1": "bar", "p2": "bar"}, metadata={"payload_kg": 10},
                         name="bench.npz")
    for c in COLS:
        np.testing.assert_allclose(getattr(lg, c), getattr(ref, c), rtol=1e-15)
    assert lg.metadata["payload_kg"] == 10.0 and lg.lines is None and lg.name == "bench"
    x = ref.x.copy()
    x[17] = np.nan
    with pytest.raises(InputError, match="sample 17") as e:
        Log.from_arrays(ref.t, x, ref.p1, ref.p2, ref.u, name="bench.npz")
    assert e.value.field == "x" and "bench.npz" in str(e.value)
    with pytest.raises(InputError, match="has 10 samples"):
        Log.from_arrays(ref.t, ref.x, ref.p1[:10], ref.p2, ref.u)
    with pytest.raises(InputError, match="one-dimensional"):
        Log.from_arrays(ref.t, ref.x, ref.p1, ref.p2, ref.u[:, None])
    with pytest.raises(InputError, match="unknown unit 'furlong'"):
        Log.from_arrays(ref.t, ref.x, ref.p1, ref.p2, ref.u, units={"x": "furlong"})
    # the plausibility checks run on arrays too: bar under Pa, with the sample named
    with pytest.raises(InputError, match=r"p1 peaks at .* write p1\[bar\]"):
        Log.from_arrays(ref.t, ref.x, ref.p1 / 1e5, ref.p2, ref.u, name="bench.npz")
    t = ref.t.copy()
    t[50] = t[49]
    with pytest.raises(InputError, match="time does not increase.*sample 50"):
        Log.from_arrays(t, ref.x, ref.p1, ref.p2, ref.u)
    assert ref.x[0] == pytest.approx(0.0200, abs=2e-3)  # the input arrays were not modified


# -- the reader against float() --------------------------------------------------------------

_token = st.builds(
    lambda sign, ip, point, fp: sign + ip + (("." + fp) if point else ""),
    st.sampled_from(["", "-"]),
    st.text("0123456789", min_size=0, max_size=9),
    st.booleans(),
    st.text("0123456789", min_size=0, max_size=12),
).filter(lambda s: any(c.isdigit() for c in s))


@settings(max_examples=60, deadline=None)
@given(st.lists(_token, min_size=1, max_size=40), st.sampled_from([",", ";", "\t"]))
def test_reader_is_bit_identical_to_float(tmp_path_factory, tokens, delim):
    """Any decimal token in the x column (read as m) is the double float() makes of it."""
    n = 100
    xs = [tokens[i % len(tokens)] for i in range(n)]
    rows = [delim.join([f"{i * 1e-3:.3f}", x, "15", "29", "1.5"]) for i, x in enumerate(xs)]
    text = delim.join(["t", "x", "p1[bar]", "p2[bar]", "u"]) + "\n" + "\n".join(rows) + "\n"
    p = tmp_path_factory.mktemp("tok") / "run.csv"
    p.write_text(text)
    lg = load_log(p, options=LoadOptions(plausibility=False, x_margin=1e30))
    want = np.array([float(x) for x in xs])
    assert np.array_equal(lg.x.view(np.uint64), want.view(np.uint64))


@settings(max_examples=25, deadline=None)
@given(delim=st.sampled_from([",", ";", "\t"]), comma=st.booleans(), quote=st.booleans(),
       units_row=st.booleans(), bom=st.booleans(), crlf=st.booleans(), gz=st.booleans())
def test_any_combination_of_format_features(tmp_path_factory, reference, delim, comma, quote,
                                            units_row, bom, crlf, gz):
    decimal = "," if comma and delim != "," else "."
    kw = dict(delim=delim, decimal=decimal, quote=quote, newline="\r\n" if crlf else "\n")
    if units_row:
        kw.update(header=list(COLS), units_row=["s", "mm", "bar", "bar", "V"])
    raw = _text(**kw).encode()
    data = (b"\xef\xbb\xbf" if bom else b"") + raw
    p = tmp_path_factory.mktemp("combo") / ("run.csv.gz" if gz else "run.csv")
    p.write_bytes(gzip.compress(data) if gz else data)
    _same(load_log(p), reference)
