"""The identify flags for the settings of IdentifyConfig that only the Python API had:
structure search and uncertainty (covariance, priors, conditional intervals)."""

from __future__ import annotations

import pytest

import identification
from cli_harness import check_guarantees, run_cli
from hydroarc.cli import build_parser
from hydroarc.identify_cmd import identify_config
from hydroarc_jax.errors import InputError
from identification import IdentifyConfig


def _cfg(*flags) -> IdentifyConfig:
    args = build_parser("identify").parse_args(["identify", "logs/", "--out", "p.json", *flags])
    return identify_config(args)


def test_defaults_equal_the_python_api_defaults():
    cfg, ref = _cfg(), IdentifyConfig()
    for f in ("covariance", "valve_model", "delay_samples", "leakage_search", "carry_priors",
              "propagate_held", "prior_std", "max_rel_std", "prefix_s", "segment_s",
              "max_iter", "fit_valve", "plant_config"):
        assert getattr(cfg, f) == getattr(ref, f), f


def test_structure_search_flags():
    cfg = _cfg("--valve-order", "2", "--valve-model", "config", "--delay-samples", "1",
               "--no-leakage-search")
    assert cfg.plant_config.valve_order == 2 and cfg.valve_model == "config"
    assert cfg.delay_samples == 1 and cfg.leakage_search is False
    cfg = _cfg("--no-structure-search")
    assert (cfg.valve_model, cfg.delay_samples, cfg.leakage_search) == ("config", 0, False)
    cfg = _cfg("--no-structure-search", "--delay-samples", "2")
    assert cfg.delay_samples == 2 and cfg.valve_model == "config"


def test_uncertainty_flags():
    cfg = _cfg("--covariance", "logs", "--max-rel-std", "0.25", "--prior-std",
               "kq1=1e-9,Ctm=2e-13", "--prior-std", "vs=0.003", "--carry-priors", "Ctm,Cem1",
               "--conditional-intervals", "--prefix-s", "0.5")
    assert cfg.covariance == "logs" and cfg.max_rel_std == 0.25
    assert dict(cfg.prior_std) == {"kq1": 1e-9, "Ctm": 2e-13, "vs": 0.003}
    assert cfg.carry_priors == ("Ctm", "Cem1") and cfg.propagate_held is False
    assert cfg.prefix_s == 0.5
    assert _cfg("--carry-priors", "none").carry_priors == ()
    assert _cfg("--covariance", "gauss-newton").covariance == "gauss-newton"


@pytest.mark.parametrize("flags, field, text", [
    (["--delay-samples", "x"], "--delay-samples", "0..50"),
    (["--delay-samples", "51"], "--delay-samples", "0..50"),
    (["--no-structure-search", "--valve-model", "auto"], "--no-structure-search", "contradicts"),
    (["--prior-std", "kq1=-1"], "--prior-std", "> 0"),
    (["--prior-std", "foo=1"], "--prior-std", "unknown parameter 'foo'"),
    (["--prior-std", "kq1"], "--prior-std", "NAME=STD"),
    (["--carry-priors", "Ctm,bogus"], "--carry-priors", "bogus"),
    (["--max-rel-std", "0"], "--max-rel-std", "(0, 10]"),
    (["--max-rel-std", "nan"], "--max-rel-std", "(0, 10]"),
    (["--prefix-s", "-1"], "--prefix-s", "> 0"),
    (["--segment-s", "0"], "--segment-s", "> 0"),
])
def test_bad_values_name_the_flag(flags, field, text):
    with pytest.raises(InputError) as e:
        _cfg(*flags)
    assert e.value.field == field and text in str(e.value)


def test_bad_flag_is_exit_2_before_anything_is_read_or_written(tmp_path):
    rc, _, err = check_guarantees(["identify", tmp_path / "nothing", "--out",
                                   tmp_path / "p.json", "--prior-std", "beta_e=0"], tmp_path)
    assert rc == 2 and "--prior-std" in err and not (tmp_path / "p.json").exists()
    rc, _, err = run_cli(["identify", "x", "--out", "p.json", "--covariance", "hac"])
    assert rc == 2 and "invalid choice" in err


def test_the_cli_hands_the_config_to_identify(tmp_path, monkeypatch):
    seen = {}

    class Stop(Exception):
        pass

    def fake(paths, config=None, **kw):
        seen["config"], seen["kw"] = config, kw
        raise Stop("stub")

    monkeypatch.setattr(identification, "identify", fake)
    rc, _, err = run_cli(["identify", tmp_path, "--out", tmp_path / "p.json", "--quiet",
                          "--covariance", "segments", "--no-structure-search",
                          "--conditional-intervals", "--fix", "vs=0.012"])
    assert rc == 1 and "Stop" in err                   # the stub's "unexpected" error
    cfg = seen["config"]
    assert isinstance(cfg, IdentifyConfig)
    assert cfg.covariance == "segments" and cfg.valve_model == "config"
    assert cfg.propagate_held is False and cfg.fixed == {"vs": 0.012}
    assert set(seen["kw"]) == {"init", "validate", "progress"}


def test_help_explains_the_flags():
    rc, out, _ = run_cli(["identify", "--help"])
    assert rc == 0
    for flag in ("--valve-order", "--valve-model", "--delay-samples", "--no-leakage-search",
                 "--no-structure-search", "--covariance", "--max-rel-std", "--prior-std",
                 "--carry-priors", "--conditional-intervals", "--prefix-s"):
        assert flag in out, flag
    assert "structure search" in out and "uncertainty" in out and "Student-t" in out
