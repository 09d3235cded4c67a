"""What loggers write beyond the bundled format: ISO-8601 and epoch time stamps, jitter and
short gaps (resampling), the command in % or mA, gzip, Parquet and a per-log payload; each
loads to the arrays of the plain log, and each refusal names the file, line and column."""

import datetime
import gzip

import numpy as np
import pytest

from hydroarc_jax.errors import InputError
from identification.logs import LoadOptions, load_log, load_logs, resample

N = 400


def _rows(t_cells=None, u_scale=1.0, u_fmt="%.5f"):
    rng = np.random.default_rng(3)
    t = np.arange(N) * 1e-3
    x = 20.0 + 100.0 * t + 0.3 * rng.standard_normal(N)
    p1 = 15.0 + 0.3 * rng.standard_normal(N)
    p2 = 29.0 + 0.3 * rng.standard_normal(N)
    u = 2.0 * np.sin(20 * t) + 0.5
    tc = t_cells if t_cells is not None else [f"{v:.4f}" for v in t]
    return [[tc[i], f"{x[i]:.4f}", f"{p1[i]:.4f}", f"{p2[i]:.4f}", u_fmt % (u[i] * u_scale)]
            for i in range(N)]


def _csv(rows, header=("t[s]", "x[mm]", "p1[bar]", "p2[bar]", "u[V]"), meta=""):
    return meta + ",".join(header) + "\n" + "".join(",".join(r) + "\n" for r in rows)


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    p = tmp_path_factory.mktemp("plain") / "run.csv"
    p.write_text(_csv(_rows()))
    return load_log(p)


def test_iso_8601_time_stamps_give_time_from_the_first_sample(tmp_path, plain):
    t0 = datetime.datetime(2026, 3, 1, 12, 0, 0, tzinfo=datetime.timezone.utc)
    cells = [(t0 + datetime.timedelta(milliseconds=i)).isoformat(timespec="milliseconds")
             .replace("+00:00", "Z") for i in range(N)]
    p = tmp_path / "iso.csv"
    p.write_text(_csv(_rows(cells), header=("time", "x[mm]", "p1[bar]", "p2[bar]", "u[V]")),
                 encoding="utf-8")
    from identification.logs import parse_column_map

    lg = load_log(p, column_map=parse_column_map("time=t"))
    np.testing.assert_allclose(lg.t, plain.t, rtol=0, atol=1e-12)
    assert np.array_equal(lg.x, plain.x) and lg.t[0] == 0.0
    # a space for the T, no zone
    p2 = tmp_path / "iso2.csv"
    p2.write_text(_csv(_rows([c.replace("T", " ").rstrip("Z") for c in cells])))
    np.testing.assert_allclose(load_log(p2).t, plain.t, rtol=0, atol=1e-12)
    # a broken stamp is named by line and column
    bad = [c if i != 123 else "2026-03-01T12:00:xx" for i, c in enumerate(cells)]
    p3 = tmp_path / "iso3.csv"
    p3.write_text(_csv(_rows(bad)))
    with pytest.raises(InputError, match="ISO-8601") as e:
        load_log(p3)
    assert e.value.line == 125 and e.value.field == "t[s]"


def test_epoch_seconds_and_milliseconds(tmp_path, plain):
    for unit, scale, start in (("s", 1.0, 1_767_225_600.0), ("ms", 1e3, 1_767_225_600_000.0)):
        cells = [f"{start + i * 1e-3 * scale:.4f}" for i in range(N)]
        p = tmp_path / f"epoch_{unit}.csv"
        p.write_text(_csv(_rows(cells), header=(f"t[{unit}]", "x[mm]", "p1[bar]", "p2[bar]", "u[V]")))
        lg = load_log(p)
        assert lg.t[0] == 0.0 and lg.metadata["t0_epoch_s"] == pytest.approx(1_767_225_600.0)
        np.testing.assert_allclose(lg.t, plain.t, rtol=0, atol=1e-6)


def _jittered(tmp_path, gap_at=None, gap_s=0.0, name="jitter.csv"):
    rng = np.random.default_rng(5)
    t = np.arange(N) * 1e-3 + rng.uniform(-2e-4, 2e-4, N)
    t[0] = 0.0
    if gap_at is not None:
        t[gap_at:] += gap_s
    t = np.array([float(f"{v:.6f}") for v in t])  # as the file holds them
    rows = _rows([f"{v:.6f}" for v in t])
    p = tmp_path / name
    p.write_text(_csv(rows))
    return p, t


def test_jitter_is_refused_without_resampling_and_read_with_it(tmp_path, plain):
    p, t = _jittered(tmp_path)
    with pytest.raises(InputError, match="irregular sampling.*resample"):
        load_log(p)
    lg = load_log(p, options=LoadOptions(resample=1e-3))
    np.testing.assert_allclose(np.diff(lg.t), 1e-3, rtol=1e-9)
    assert lg.t[0] == 0.0 and lg.t[-1] <= t[-1]
    # x is interpolated linearly between the logged samples; u is held from its sample on
    k = 200
    j = np.searchsorted(t, lg.t[k], side="right") - 1
    w = (lg.t[k] - t[j]) / (t[j + 1] - t[j])
    assert lg.x[k] == pytest.approx(plain.x[j] + w * (plain.x[j + 1] - plain.x[j]), rel=1e-12)
    assert lg.u[k] == plain.u[j]
    assert "resampled" in lg.metadata


def test_resampling_refuses_a_gap_above_the_limit(tmp_path):
    p, _ = _jittered(tmp_path, gap_at=250, gap_s=0.02)
    with pytest.raises(InputError, match="gap of .* longer than the 10 ms") as e:
        load_log(p, options=LoadOptions(resample=1e-3))
    assert e.value.line == 250 + 2 and e.value.field == "t[s]"
    lg = load_log(p, options=LoadOptions(resample=1e-3, max_gap_s=0.05))
    assert np.all(np.isclose(np.diff(lg.t), 1e-3))


def test_resample_holds_the_command():
    t = np.array([0.0, 0.0015, 0.0031, 0.004])
    data = {"t": t, "x": np.array([0.0, 1.5, 3.1, 4.0]), "u": np.array([1.0, 2.0, 3.0, 4.0])}
    out, _ = resample(data, 1e-3, 0.01)
    np.testing.assert_allclose(out["t"], [0, 1e-3, 2e-3, 3e-3, 4e-3])
    np.testing.assert_allclose(out["x"], [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(out["u"], [1, 1, 2, 2, 4])


def test_command_in_percent_and_in_milliamperes(tmp_path, plain):
    p = tmp_path / "pct.csv"
    p.write_text(_csv(_rows(u_scale=10.0, u_fmt="%.6f"), header=("t[s]", "x[mm]", "p1[bar]", "p2[bar]", "u[%]")))
    lg = load_log(p)  # 100 % = u_max = 10 V
    np.testing.assert_allclose(lg.u, plain.u, rtol=0, atol=2e-5)
    m = tmp_path / "ma.csv"
    m.write_text(_csv(_rows(u_scale=4.0, u_fmt="%.6f"), header=("t[s]", "x[mm]", "p1[bar]", "p2[bar]", "u[mA]")))
    with pytest.raises(InputError, match="full") as e:
        load_log(m)
    assert e.value.field == "u[mA]"
    lg = load_log(m, options=LoadOptions(u_full_scale_ma=40.0))  # +-40 mA = +-10 V
    np.testing.assert_allclose(lg.u, plain.u, rtol=0, atol=2e-5)
    m2 = tmp_path / "ma2.csv"
    m2.write_text(_csv(_rows(u_scale=4.0, u_fmt="%.6f"), header=("t[s]", "x[mm]", "p1[bar]", "p2[bar]", "u[mA]"),
                       meta="# u_full_scale_mA: 40\n"))
    np.testing.assert_allclose(load_log(m2).u, plain.u, rtol=0, atol=2e-5)


def test_gzip_by_content_not_only_by_name(tmp_path, plain):
    data = _csv(_rows()).encode()
    for name in ("run.csv.gz", "run_gz.csv"):
        p = tmp_path / name
        p.write_bytes(gzip.compress(data))
        lg = load_log(p)
        assert np.array_equal(lg.x, plain.x) and np.array_equal(lg.lines, plain.lines)
    (tmp_path / "bad.csv.gz").write_bytes(gzip.compress(data)[:200])
    with pytest.raises(InputError, match="decompress"):
        load_log(tmp_path / "bad.csv.gz")


def test_parquet(tmp_path, plain):
    pd = pytest.importorskip("pandas")
    pytest.importorskip("pyarrow")
    df = pd.DataFrame({"t[s]": plain.t, "x[mm]": plain.x * 1e3, "p1[bar]": plain.p1 / 1e5,
                       "p2[bar]": plain.p2 / 1e5, "u[V]": plain.u})
    df.to_parquet(tmp_path / "run.parquet")
    lg = load_log(tmp_path / "run.parquet")
    np.testing.assert_allclose(lg.x, plain.x, rtol=1e-15)
    assert lg.lines is None
    assert [x.name for x in load_logs([tmp_path])] == ["run"]


def test_payload_per_log(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    a.write_text(_csv(_rows()))
    b.write_text(_csv(_rows(), meta="# payload_kg: 20\n"))
    logs = load_logs([a, b], payloads={"a.csv": 12.5})
    assert logs[0].metadata["payload_kg"] == 12.5 and logs[1].metadata["payload_kg"] == 20.0
    with pytest.raises(InputError, match="--payload-kg gives 5 kg") as e:
        load_logs([b], payloads={str(b): 5.0})
    assert e.value.line == 1
    with pytest.raises(InputError, match="none of the logs"):
        load_logs([a], payloads={"c.csv": 1.0})
