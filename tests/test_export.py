"""hydroarc export: every format parses back to the gains file's float64 values bit for bit,
the C header compiles under -std=c99 -Wall -Werror, the reference filter matches scipy,
non-validated gains are refused, and no file is ever half-written."""

from __future__ import annotations

import csv
import io as _stdio
import hashlib
import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest
from pathlib import Path
import scipy.signal
from hypothesis import given, settings, strategies as st

import hydroarc_jax  # noqa: F401
from hydroarc_jax import gains_files, jsonfiles, plant_files
from hydroarc_jax.errors import InputError
from hydroarc.cli import main
from sealed import save_sealed
from hydroarc_jax import export as ex
from hydroarc_jax.controllers import SC3, SC4
from hydroarc_jax.controllers.arc import scaled_model
from hydroarc_jax.params import ArcGains, PidGains

try:
    import tomllib  # Python >= 3.11
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    tomllib = None

GCC = shutil.which("gcc")
needs_toml = pytest.mark.skipif(tomllib is None, reason="tomllib needs Python >= 3.11")
NASTY = 'end */ of /* comment ??= trigraph \\ back"slash ünïcødé \x7f del \n newline'


def odd_gains(seed=0) -> ArcGains:
    """Gains whose decimals do not terminate (1/3, 0.1 + 0.2 ...): a real round-trip test."""
    rng = np.random.default_rng(seed)
    r = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    return ArcGains(
        kp=1 / 3 * 57, k2s=0.1 + 0.2 + 18, k3s=r(5, 40),
        gamma=(r(0, 0.05), r(0, 0.5), 0.0, 0.0, 0.0, 0.0),
        theta0=(0.7 + 1e-17, r(-0.05, 0.05), 1.0, 0.0, 0.0, 0.0),
        theta_min=(0.3, -0.1, 0.5, 0.0, 0.0, 0.0), theta_max=(1.05, 0.1, 1.5, 1.0, 1.0, 1.0),
        w2=math.pi / 3, w3=math.e, wf=r(30, 80))


def odd_params():
    p = plant_files.load_params()
    return p._replace(A1=p.A1 * (1 + 1 / 3e3), kq1=p.kq1 * 1.0000000000000002, J0=78.69 / 7 * 7.1,
                      a=0.8 + 1e-9)


@pytest.fixture
def files(tmp_path):
    params_file = tmp_path / "params.json"
    plant_files.save_params(params_file, odd_params())
    gains_file = tmp_path / "gains.json"
    save_sealed(gains_file, "arc1", odd_gains(), params_file=params_file,
                validation={"held_out_mean_max_error_m": {"initial": 0.005, "tuned": 0.003},
                            "note": NASTY, "cases": [{"payload_kg": 7.5}, None]},
                provenance={"params_file": str(params_file), "objective": "mean",
                            "seeds": [0, 1], "nothing": None, "text": NASTY})
    return gains_file, params_file


def expected_numbers(gains: ArcGains, params, Ts=1e-3) -> dict:
    out = {f"gains.{k}": float(getattr(gains, k)) for k in ("kp", "k2s", "k3s", "w2", "w3", "wf")}
    for k in ("gamma", "theta0", "theta_min", "theta_max"):
        out[f"adaptation.{k}"] = [float(v) for v in getattr(gains, k)]
    out.update({f"plant.{k}": float(getattr(params, k)) for k in
                ("A1", "A2", "Vh1", "Vh2", "kq1", "kq2", "Ps", "Pr", "J0", "a", "b", "L0",
                 "stroke", "u_max")})
    out["scaling.Sc3"], out["scaling.Sc4"], out["Ts"] = SC3, SC4, Ts
    return out


def bits(v):
    return [bits(x) for x in v] if isinstance(v, list) else float(v).hex()


def check_numbers(get, expected):
    for key, want in expected.items():
        assert bits(get(key)) == bits(want), key


def _json_get(doc):
    def get(key):
        if "." not in key:
            return doc[key]
        sec, name = key.split(".")
        return doc[sec][name]
    return get


# -- round trips -------------------------------------------------------------------------


def test_json_round_trip_is_bit_exact(files):
    gains_file, params_file = files
    doc = json.loads(ex.export_gains(gains_file, "json"))
    check_numbers(_json_get(doc), expected_numbers(odd_gains(), odd_params()))
    assert doc["validated"] is True and doc["forced"] is False and doc["controller"] == "arc1"
    assert doc["units"]["plant.kq1"] == "m^3/(s sqrt(Pa) V)" and doc["units"]["Ts"] == "s"
    assert doc["provenance"]["params_source"] == str(params_file)
    assert doc["provenance"]["tuning"]["objective"] == "mean"
    assert doc["validation"]["held_out_mean_max_error_m"]["tuned"] == 0.003


@needs_toml
def test_toml_parses_with_tomllib_and_is_bit_exact(files):
    gains_file, _ = files
    text = ex.export_gains(gains_file, "toml")
    doc = tomllib.loads(text)
    check_numbers(_json_get(doc), expected_numbers(odd_gains(), odd_params()))
    assert doc["validated"] is True
    assert doc["provenance"]["tuning"]["text"] == NASTY  # strings survive TOML escaping
    assert doc["validation"]["note"] == NASTY
    assert "nothing" not in doc["provenance"]["tuning"]  # TOML has no null
    assert re.search(r"^kq1 = .*# m\^3/\(s sqrt\(Pa\) V\)$", text, re.M)  # units in comments
    np.testing.assert_array_equal(doc["reference_filter"]["Ad"],
                                  json.loads(ex.export_gains(gains_file, "json"))
                                  ["reference_filter"]["Ad"])


def test_csv_round_trip_is_bit_exact(files):
    gains_file, _ = files
    rows = list(csv.DictReader(_stdio.StringIO(ex.export_gains(gains_file, "csv"))))
    table = {}
    for r in rows:
        key = r["name"] if r["section"] == "meta" else f"{r['section']}.{r['name']}"
        if r["index"] == "":
            table[key] = r["value"]
        else:
            table.setdefault(key, []).append(float(r["value"]))

    def get(key):
        v = table[key]
        return v if isinstance(v, list) else float(v)

    check_numbers(get, expected_numbers(odd_gains(), odd_params()))
    assert table["validated"] == "true"
    units = {f"{r['section']}.{r['name']}": r["unit"] for r in rows}
    assert units["plant.A1"] == "m^2"


@needs_toml
@given(values=st.lists(st.floats(min_value=1e-12, max_value=1e6, allow_subnormal=False),
                       min_size=6, max_size=6))
@settings(max_examples=25, deadline=None)
def test_any_float64_survives_every_text_format(tmp_path_factory, values):
    tmp = tmp_path_factory.mktemp("h")
    g = ArcGains(kp=values[0], k2s=values[1], k3s=values[2], w2=values[3], w3=values[4],
                 wf=values[5] % 500 + 1.0)
    path = tmp / "g.json"
    save_sealed(path, "arc1", g)
    exp = {f"gains.{k}": float(getattr(g, k)) for k in ("kp", "k2s", "k3s", "w2", "w3", "wf")}
    check_numbers(_json_get(json.loads(ex.export_gains(path, "json"))), exp)
    check_numbers(_json_get(tomllib.loads(ex.export_gains(path, "toml"))), exp)


@pytest.mark.skipif(GCC is None, reason="gcc not installed")
def test_c_header_compiles_and_holds_the_exact_bits(files, tmp_path):
    gains_file, _ = files
    header = tmp_path / "hydroarc_gains.h"
    assert main(["export", str(gains_file), "--format", "c-header", "--out", str(header)]) == 0
    flags = ["-std=c99", "-Wall", "-Werror", "-pedantic"]
    subprocess.run([GCC, *flags, "-fsyntax-only", "-x", "c", str(header)], check=True,
                   capture_output=True)
    # Instantiate every numeric macro and print its bits with %a.
    text = header.read_text()
    names = re.findall(r"^#define (HYDROARC_\w+) (.+)$", text, re.M)
    body = []
    for name, value in names:
        if value.startswith('"') or name.endswith(("_LEN", "_ROWS", "_COLS")) or name in (
                "HYDROARC_EXPORT_H", "HYDROARC_VERSION", "HYDROARC_VALIDATED", "HYDROARC_FORCED"):
            continue
        if value.startswith("{ {"):
            body.append(f"{{ static const double m[{name}_ROWS][{name}_COLS] = {name};"
                        f" for (int i = 0; i < {name}_ROWS; i++) for (int j = 0; j < {name}_COLS;"
                        f" j++) printf(\"{name} %d,%d %a\\n\", i, j, m[i][j]); }}")
        elif value.startswith("{"):
            body.append(f"{{ static const double v[{name}_LEN] = {name};"
                        f" for (int i = 0; i < {name}_LEN; i++)"
                        f" printf(\"{name} %d %a\\n\", i, v[i]); }}")
        else:
            body.append(f'printf("{name} - %a\\n", (double)({name}));')
    src = tmp_path / "use.c"
    src.write_text('#include <stdio.h>\n#include "hydroarc_gains.h"\nint main(void) {\n'
                   + "\n".join(body) + '\nprintf("HYDROARC_VALIDATED - %d\\n", HYDROARC_VALIDATED);\n'
                   'printf("HYDROARC_CONTROLLER - %s\\n", HYDROARC_CONTROLLER);\nreturn 0;\n}\n')
    exe = tmp_path / "use"
    subprocess.run([GCC, *flags, "-o", str(exe), str(src), "-I", str(tmp_path)], check=True,
                   capture_output=True)
    out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    got = {}
    for line in out.splitlines():
        name, idx, val = line.split(" ")
        got.setdefault(name, {})[idx] = val
    assert got["HYDROARC_VALIDATED"]["-"] == "1" and got["HYDROARC_CONTROLLER"]["-"] == "arc1"
    doc = json.loads(ex.export_gains(gains_file, "json"))
    macro = {e.section + "." + e.name: ex.c_macro_name(e) for e in ex.build_export(gains_file)
             if e.section not in ("provenance", "validation")}
    n_checked = 0
    for key, want in expected_numbers(odd_gains(), odd_params()).items():
        name = macro[key if "." in key else "meta." + key]
        if isinstance(want, list):
            for i, w in enumerate(want):
                assert float.fromhex(got[name][str(i)]) == w, (key, i)
        else:
            assert float.fromhex(got[name]["-"]) == want, key
        n_checked += 1
    for i, row in enumerate(doc["reference_filter"]["Ad"]):
        for j, w in enumerate(row):
            assert float.fromhex(got["HYDROARC_REF_AD"][f"{i},{j}"]) == w
    assert n_checked >= 20


# -- contents ----------------------------------------------------------------------------


@pytest.mark.parametrize("Ts", [1e-3, 2e-3])
def test_reference_filter_matches_scipy_zoh(files, Ts):
    gains_file, _ = files
    # another period than the judged 1 ms is not validated: forced (the numbers are the test)
    doc = json.loads(ex.export_gains(gains_file, "json", Ts=Ts, force=Ts != 1e-3))
    assert doc["Ts"] == Ts
    wf = odd_gains().wf
    rf = doc["reference_filter"]
    A, B = np.array(rf["A"]), np.array(rf["B"])
    np.testing.assert_array_equal(A, [[0, 1, 0], [0, 0, 1], [-wf**3, -3 * wf**2, -3 * wf]])
    np.testing.assert_array_equal(B, [0, 0, wf**3])
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B[:, None], np.eye(3), np.zeros((3, 1))), Ts,
                                            method="zoh")
    Adj, Bdj = np.array(rf["Ad"]), np.array(rf["Bd"])
    # The export writes the closed form of reference.discretize (numpy; no JAX started):
    # within a few ulps of each entry of a 60-digit exponential (tests/test_reference_filter.py).
    # scipy's Pade result is itself off by ~1e-16 of the largest entry, more in the small
    # ones, so the comparison with scipy is normwise. (The JAX expm exported before agreed
    # with scipy only to 7e-13 of the largest entry.)
    assert np.abs(Adj - Ad).max() <= 1e-14 * np.abs(Ad).max()
    assert np.abs(Bdj - Bd[:, 0]).max() <= 1e-14 * np.abs(Bd).max()
    # The discrete filter has unit DC gain: Ad e1 + Bd = e1 (x1d -> xLd at rest), to ulps.
    np.testing.assert_allclose(Adj[:, 0] + Bdj, [1, 0, 0], rtol=0, atol=1e-15 * np.abs(Bdj).max())


def test_derived_constants_match_the_controller(files):
    gains_file, _ = files
    doc = json.loads(ex.export_gains(gains_file, "json"))
    sm = scaled_model(odd_params())
    for k, v in doc["derived"].items():
        np.testing.assert_allclose(v, float(getattr(sm, k)), rtol=1e-15, err_msg=k)


def test_plant_source_order(files, tmp_path):
    gains_file, params_file = files
    # 1. provenance.params_file
    doc = json.loads(ex.export_gains(gains_file, "json"))
    assert doc["plant"]["A1"] == odd_params().A1 != plant_files.load_params().A1
    # 2. --params overrides it; the gains were judged on another plant: refused unless forced
    other = tmp_path / "other.json"
    plant_files.save_params(other, plant_files.load_params()._replace(J0=80.5))
    with pytest.raises(InputError, match="plant.J0 changed") as e:
        ex.export_gains(gains_file, "json", params_path=other)
    assert e.value.field == "validation.seal"
    doc = json.loads(ex.export_gains(gains_file, "json", params_path=other, force=True))
    assert doc["plant"]["J0"] == 80.5 and doc["provenance"]["params_source"] == str(other)
    assert doc["validated"] is False and doc["forced"] is True
    assert "plant.J0" in doc["provenance"]["seal_mismatch"]
    # 3. no params_file: the bundled defaults
    plain = tmp_path / "plain.json"
    save_sealed(plain, "arc1", ArcGains())
    doc = json.loads(ex.export_gains(plain, "json"))
    assert doc["plant"] == {k: float(getattr(plant_files.load_params(), k)) for k in doc["plant"]}
    # a relative params_file resolves beside the gains file
    rel = tmp_path / "rel.json"
    save_sealed(rel, "arc1", ArcGains(), params_file=params_file,
                provenance={"params_file": params_file.name})
    assert json.loads(ex.export_gains(rel, "json"))["plant"]["A1"] == odd_params().A1


def test_params_hash_mismatch_and_missing_file(files, tmp_path):
    gains_file, params_file = files
    digest = jsonfiles.sha256_file(params_file)
    good = tmp_path / "hashed.json"
    save_sealed(good, "arc1", ArcGains(), params_file=params_file,
                provenance={"params_file": str(params_file), "params_sha256": digest})
    ex.export_gains(good, "json")
    plant_files.save_params(params_file, plant_files.load_params())  # the file changed after tuning
    with pytest.raises(InputError, match="changed since the gains were tuned"):
        ex.export_gains(good, "json")
    gone = tmp_path / "gone.json"
    save_sealed(gone, "arc1", ArcGains(),
                provenance={"params_file": str(tmp_path / "missing.json")})
    with pytest.raises(InputError, match="pass --params"):
        ex.export_gains(gone, "json")


@needs_toml
def test_pid_export(tmp_path):
    path = tmp_path / "pid.json"
    save_sealed(path, "pid", PidGains(Kp=123.4 + 1 / 3))
    doc = json.loads(ex.export_gains(path, "json"))
    assert doc["controller"] == "pid" and doc["gains"]["Kp"] == 123.4 + 1 / 3
    assert doc["units"]["gains.Kp"] == "V/m" and "adaptation" not in doc
    if GCC:
        h = tmp_path / "pid.h"
        ex.export_gains(path, "c-header", out=h)
        subprocess.run([GCC, "-std=c99", "-Wall", "-Werror", "-fsyntax-only", "-x", "c", str(h)],
                       check=True)
    tomllib.loads(ex.export_gains(path, "toml"))


# -- refusal and atomic writes -----------------------------------------------------------


def test_bundled_paper_gains_are_refused_without_force(tmp_path, capsys):
    paper = jsonfiles.data_path("gains_arc_paper.json")
    out = tmp_path / "x.h"
    assert main(["export", str(paper), "--format", "c-header", "--out", str(out)]) == 2
    assert "validated" in capsys.readouterr().err and not out.exists()
    assert main(["export", str(paper), "--format", "c-header", "--out", str(out), "--force"]) == 0
    text = out.read_text()
    assert "#define HYDROARC_VALIDATED 0" in text and "NOT validated" in text
    assert "#define HYDROARC_FORCED 1" in text


@needs_toml
def test_refused_or_bad_export_leaves_the_old_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    gains_files.save_gains(bad, "arc1", ArcGains(), validated=False)
    out = tmp_path / "gains.toml"
    out.write_text("old content\n")
    assert main(["export", str(bad), "--out", str(out)]) == 2  # format from the suffix
    assert out.read_text() == "old content\n"
    doc = json.loads(bad.read_text())
    doc["validated"] = "yes"
    bad.write_text(json.dumps(doc))
    assert main(["export", str(bad), "--out", str(out), "--force"]) == 2
    assert "expected true or false" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nope.json"), "--format", "json"]) == 2
    assert main(["export", str(bad), "--out", str(tmp_path / "x.bin")]) == 2  # no format
    assert out.read_text() == "old content\n"
    good = tmp_path / "good.json"
    save_sealed(good, "arc1", ArcGains())
    assert main(["export", str(good), "--out", str(out)]) == 0
    assert tomllib.loads(out.read_text())["validated"] is True
    # the export and, beside it, the validation record of the sealed gains
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.json", "gains.toml",
                                                          "gains.validation.json", "good.json"]


def test_stdout_export(tmp_path, capsys):
    good = tmp_path / "good.json"
    save_sealed(good, "arc1", ArcGains())
    assert main(["export", str(good), "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["gains"]["kp"] == 19.0


def test_tune_provenance_conventions(tmp_path):
    """'hydroarc tune' records the bundled plant as "bundled default (...)" with the bundled
    file's sha256, and in-memory parameters with no file at all."""
    bundled_sha = jsonfiles.sha256_file(jsonfiles.data_path(plant_files.DEFAULT_PARAMS_FILE))
    g = tmp_path / "tuned.json"
    save_sealed(g, "arc1", ArcGains(),
                provenance={"params_file": "bundled default (data/plant_params.json)",
                            "params_sha256": bundled_sha, "Ts": 1e-3})
    doc = json.loads(ex.export_gains(g, "json"))
    assert doc["plant"]["A1"] == plant_files.load_params().A1
    assert doc["provenance"]["params_sha256"] == bundled_sha
    save_sealed(g, "arc1", ArcGains(),
                provenance={"params_file": "bundled default", "params_sha256": "0" * 64})
    with pytest.raises(InputError, match="changed since the gains were tuned"):
        ex.export_gains(g, "json")
    save_sealed(g, "arc1", ArcGains(), odd_params(),
                provenance={"params_file": "in-memory PlantParams", "params_sha256": "1" * 64})
    with pytest.raises(InputError, match="pass --params"):
        ex.export_gains(g, "json")
    other = tmp_path / "p.json"
    plant_files.save_params(other, odd_params())
    assert json.loads(ex.export_gains(g, "json", params_path=other))["plant"]["A1"] == \
        odd_params().A1


def test_export_from_objects_needs_no_files():
    """A notebook user exports in-memory gains and params; unvalidated gains are refused."""
    from hydroarc_jax.params import ArcGains, PlantParams

    gains, params = ArcGains(kp=23.5), PlantParams(kq1=3.6e-8)
    with pytest.raises(InputError, match="validation gate"):
        ex.export_entries("arc1", gains, params)
    doc = json.loads(ex.render(ex.export_entries("arc1", gains, params, validated=True), "json"))
    assert doc["gains"]["kp"] == 23.5 and doc["plant"]["kq1"] == 3.6e-8
    assert doc["adaptation"]["gamma"] == list(gains.gamma)
    assert doc["provenance"]["params_source"] == "in memory"


def test_cli_c_controller_writes_the_folder_and_refuses_unvalidated(tmp_path, capsys):
    """`hydroarc export G.json --format c-controller --out DIR` (the interface of the issue)."""
    from hydroarc_jax.c_controller import FILES

    paper = str(jsonfiles.data_path("gains_arc_paper.json"))
    out = tmp_path / "ctrl"
    assert main(["export", paper, "--format", "c-controller", "--out", str(out)]) == 2
    assert "validated" in capsys.readouterr().err and not out.exists()
    assert main(["export", paper, "--format", "c-controller", "--out", str(out), "--force"]) == 0
    assert set(FILES) <= {p.name for p in out.iterdir()}
    header = (out / "hydroarc_controller.h").read_text()
    assert "hydroarc_step" in header and "hydroarc_state_size" in header
    assert hashlib.sha256(Path(paper).read_bytes()).hexdigest() in (
        out / "hydroarc_controller.c").read_text() + header


@pytest.mark.parametrize("fmt", ["json", "c-header"])
def test_another_period_than_the_judged_one_is_refused_unless_forced(tmp_path, capsys, fmt):
    """Ts is part of what the gate validated: gains judged at 2 ms export at 2 ms by
    default; --ts 0.001 is refused (exit 2, nothing written) and with --force the export is
    marked not validated and forced."""
    g = tmp_path / "tuned.json"
    save_sealed(g, "arc1", ArcGains(), Ts=2e-3,
                provenance={"params_file": "bundled default (data/plant_params.json)",
                            "scenarios": {"Ts": 2e-3}})
    out = tmp_path / ("x.json" if fmt == "json" else "x.h")
    assert main(["export", str(g), "--format", fmt, "--out", str(out)]) == 0
    text = out.read_text()
    if fmt == "json":
        doc = json.loads(text)
        assert doc["Ts"] == 2e-3 and doc["validated"] is True and doc["forced"] is False
    else:
        assert "#define HYDROARC_TS 0.002" in text and "#define HYDROARC_VALIDATED 1" in text
    out.unlink()
    assert main(["export", str(g), "--format", fmt, "--out", str(out), "--ts", "0.001"]) == 2
    err = capsys.readouterr().err
    assert "validation.seal.judged.Ts" in err and "0.002" in err and not out.exists()
    assert main(["export", str(g), "--format", fmt, "--out", str(out), "--ts", "0.001",
                 "--force"]) == 0
    text = out.read_text()
    if fmt == "json":
        doc = json.loads(text)
        assert doc["Ts"] == 1e-3 and doc["validated"] is False and doc["forced"] is True
        assert doc["provenance"]["Ts_judged"] == 2e-3 and doc["provenance"]["Ts_forced"]
    else:
        assert "#define HYDROARC_TS 0.001" in text and "#define HYDROARC_VALIDATED 0" in text
        assert "#define HYDROARC_FORCED 1" in text
    # the same period, given explicitly, is the validated one
    assert main(["export", str(g), "--format", fmt, "--out", str(out), "--ts", "0.002"]) == 0
    assert ("#define HYDROARC_VALIDATED 1" in out.read_text() if fmt == "c-header"
            else json.loads(out.read_text())["validated"] is True)


def test_c_controller_at_another_period_is_refused_unless_forced(tmp_path, capsys):
    g = tmp_path / "tuned.json"
    save_sealed(g, "arc1", ArcGains(),
                provenance={"params_file": "bundled default (data/plant_params.json)",
                            "scenarios": {"Ts": 1e-3}})
    out = tmp_path / "ctrl"
    assert main(["export", str(g), "--format", "c-controller", "--out", str(out), "--ts",
                 "0.004"]) == 2
    assert not out.exists()
    assert main(["export", str(g), "--format", "c-controller", "--out", str(out), "--ts",
                 "0.004", "--force"]) == 0
    c = (out / "hydroarc_controller.c").read_text()
    assert "validated: false" in c and "Ts_forced: true" in c


def test_header_and_csv_carry_a_summary_and_the_record_is_a_file_beside(files, tmp_path):
    """The validation record goes into NAME.validation.json beside the export; the C header
    and the CSV hold its summary (sha256, headline numbers), not the record."""
    gains_file, _ = files
    record = json.loads(gains_file.read_text())["validation"]
    h = tmp_path / "gains.h"
    c = tmp_path / "gains.csv"
    summary = ex.validation_summary(record)
    assert summary["record_sha256"] == jsonfiles.sha256_json(record)
    for out, fmt in ((h, "c-header"), (c, "csv")):
        assert main(["export", str(gains_file), "--format", fmt, "--out", str(out)]) == 0
        side = json.loads((tmp_path / "gains.validation.json").read_text())
        assert side["validation"] == record and side["export"] == out.name
    text = h.read_text()
    assert f"validation record_sha256: {summary['record_sha256']}" in text
    assert "held_out_mean_max_error_m" not in text and "payload_kg" not in text
    rows = [r for r in csv.DictReader(_stdio.StringIO(c.read_text()))
            if r["section"] == "validation"]
    assert {r["name"] for r in rows} == set(summary)
    # a validation record with the gate's numbers: the headline is in the summary
    s = ex.validation_summary({"validated": True, "loss_tuned": 0.5, "loss_initial": 0.75,
                               "tuned": {"x": 1}, "acceptance": {"passed": True, "failed": [],
                                                                 "summary": "8/8 passed"},
                               "seal": {"sha256": "ab" * 32, "components": {}}})
    assert s["loss_tuned"] == 0.5 and s["acceptance_passed"] is True
    assert s["fingerprint"] == "ab" * 32
    assert s["acceptance_failed"] == 0 and "tuned" not in s


def test_cli_st_writes_the_function_block_and_its_record(tmp_path, capsys):
    paper = str(jsonfiles.data_path("gains_arc_paper.json"))
    out = tmp_path / "plc"
    assert main(["export", paper, "--format", "st", "--out", str(out)]) == 2
    assert "validated" in capsys.readouterr().err and not out.exists()
    assert main(["export", paper, "--format", "st", "--out", str(out), "--force"]) == 0
    st_text = (out / "hydroarc_controller.st").read_text()
    assert "FUNCTION_BLOCK FB_Hydroarc_ARC1" in st_text and "END_FUNCTION_BLOCK" in st_text
    assert "validated: false" in st_text
    rec = json.loads((out / "export_record.json").read_text())
    assert rec["format"] == "hydroarc.controller-export" and rec["validated"] is False
    assert rec["gains"]["kp"] == json.loads(Path(paper).read_text())["gains"]["kp"]
