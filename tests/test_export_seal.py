"""The sealed validation: the gate fingerprints what it judged (gains, plant values and
structure, acceptance spec, reference gains, Ts, package version, verdict) into the gains
file, and every export format recomputes the fingerprint and refuses a mismatch, naming what
changed, unless --force, which the export records as forced and not validated."""

from __future__ import annotations

import json

import pytest

from hydroarc.cli import main
from hydroarc_jax import gains_files, plant_files, seal
from hydroarc_jax.export import load_for_export
from hydroarc_jax.errors import InputError
from hydroarc_jax.jsonfiles import data_path
from hydroarc_jax.params import ArcGains
from sealed import save_sealed

TUNED = ArcGains(kp=33.4, k2s=21.0, k3s=24.0, gamma=(0.01, 0.2, 0.0, 0.0, 0.0, 0.0))
FORMATS = ("json", "toml", "c-header", "csv", "c-controller")


def _export(path, fmt, out, *extra):
    return main(["export", str(path), "--format", fmt, "--out", str(out), *extra])


@pytest.fixture
def sealed(tmp_path):
    return save_sealed(tmp_path / "gains.json", "arc1", TUNED)


def test_a_sealed_file_exports_as_validated_in_every_format(sealed, tmp_path):
    for fmt in FORMATS:
        out = tmp_path / f"x-{fmt}"
        assert _export(sealed, fmt, out) == 0, fmt
    assert json.loads((tmp_path / "x-json").read_text())["validated"] is True
    assert "#define HYDROARC_VALIDATED 1" in (tmp_path / "x-c-header").read_text()


@pytest.mark.parametrize("kp", [60.0, 1e308])
def test_an_edited_gain_is_refused_in_every_format_naming_it(sealed, tmp_path, capsys, kp):
    doc = json.loads(sealed.read_text())
    doc["gains"]["kp"] = kp
    sealed.write_text(json.dumps(doc))
    for fmt in FORMATS:
        out = tmp_path / f"x-{fmt}"
        assert _export(sealed, fmt, out) == 2, fmt
        err = capsys.readouterr().err
        assert "gains.kp changed" in err and "validation.seal" in err, err
        assert not out.exists()


def test_forced_export_of_an_edited_file_is_recorded_as_forced(sealed, tmp_path):
    doc = json.loads(sealed.read_text())
    doc["gains"]["k2s"] = 30.0
    sealed.write_text(json.dumps(doc))
    out = tmp_path / "x.json"
    assert _export(sealed, "json", out, "--force") == 0
    exp = json.loads(out.read_text())
    assert exp["validated"] is False and exp["forced"] is True
    assert exp["provenance"]["seal_mismatch"] == ["gains.k2s"]
    assert _export(sealed, "c-header", tmp_path / "x.h", "--force") == 0
    h = (tmp_path / "x.h").read_text()
    assert "#define HYDROARC_VALIDATED 0" in h and "#define HYDROARC_FORCED 1" in h


def test_a_hand_added_validated_flag_is_not_validated(tmp_path, capsys):
    forged = tmp_path / "paper.json"
    doc = json.loads(data_path("gains_arc_paper.json").read_text())
    forged.write_text(json.dumps({**doc, "validated": True}))
    assert _export(forged, "c-header", tmp_path / "x.h") == 2
    assert "no validation seal" in capsys.readouterr().err
    with pytest.raises(InputError, match="no validation seal"):
        load_for_export(forged)
    # a seal copied from another file does not make it validated either
    other = save_sealed(tmp_path / "other.json", "arc1", TUNED)
    doc["validated"] = True
    doc["validation"] = json.loads(other.read_text())["validation"]
    forged.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=r"gains\.k2s changed; gains\.k3s changed"):
        load_for_export(forged)


def test_a_failed_verdict_flipped_to_validated_is_refused(tmp_path):
    path = tmp_path / "g.json"
    params = plant_files.load_params()
    s = seal.make_seal("arc1", TUNED, params, plant_files.plant_structure_of(None), None, TUNED,
                       1e-3, validated=False)
    gains_files.save_gains(path, "arc1", TUNED, validated=True, validation={"seal": s})
    with pytest.raises(InputError, match="'validated' flag changed"):
        load_for_export(path)


def test_a_changed_plant_file_or_structure_is_named(tmp_path):
    params_file = tmp_path / "params.json"
    p = plant_files.load_params()
    plant_files.save_params(params_file, p)
    g = save_sealed(tmp_path / "g.json", "arc1", TUNED, params_file=params_file,
                    provenance={"params_file": str(params_file)})
    assert load_for_export(g).validated
    plant_files.save_params(params_file, p._replace(beta_e=p.beta_e * 1.5))
    with pytest.raises(InputError, match=r"plant\.beta_e changed"):
        load_for_export(g)
    plant_files.save_params(params_file, p, model={"valve_order": 2})
    with pytest.raises(InputError, match="plant structure changed"):
        load_for_export(g)


def test_edited_seal_records_are_refused(sealed):
    for key, value in (("Ts", 2e-3), ("package_version", "0.0.1"),
                       ("reference_gains", {"kp": 1.0})):
        doc = json.loads(sealed.read_text())
        doc["validation"]["seal"]["judged"][key] = value
        path = sealed.with_name(f"edited-{key}.json")
        path.write_text(json.dumps(doc))
        with pytest.raises(InputError, match="validation.seal") as e:
            load_for_export(path, Ts=2e-3 if key == "Ts" else None)
        assert key in str(e.value) or "Ts" in str(e.value), key


def test_the_export_structure_defaults_are_the_plant_config_defaults():
    from hydroarc_jax.plant import PlantConfig

    c = PlantConfig()
    assert plant_files.MODEL_DEFAULTS == {"valve_order": c.valve_order,
                                          "n_substeps": c.n_substeps}


@pytest.mark.parametrize("fmt", ["c-header", "c-controller"])
def test_the_c_formats_refuse_values_a_float_cannot_hold(tmp_path, capsys, fmt):
    path = tmp_path / "g.json"
    for kp, field in ((1e308, "gains.kp"), (1e39, "gains.kp")):
        gains_files.save_gains(path, "arc1", TUNED._replace(kp=kp))
        out = tmp_path / "x"
        assert _export(path, fmt, out, "--force") == 2
        err = capsys.readouterr().err
        assert "does not fit a C float" in err and field in err and not out.exists()
    tiny = TUNED._replace(gamma=(0.01, 1e-50, 0.0, 0.0, 0.0, 0.0))
    gains_files.save_gains(path, "arc1", tiny)
    assert _export(path, fmt, tmp_path / "y", "--force") == 2
    assert "adaptation.gamma" in capsys.readouterr().err
    # the largest float itself passes; the text formats are for double targets
    gains_files.save_gains(path, "arc1", TUNED._replace(kp=3.4e38))
    assert _export(path, fmt, tmp_path / "z", "--force") == 0
    gains_files.save_gains(path, "arc1", TUNED._replace(kp=1e308))
    assert _export(path, "json", tmp_path / "w.json", "--force") == 0
