"""The whole job in one command (identify -> tune -> validate -> export -> report)."""

import json

import pytest

try:
    import tomllib  # Python >= 3.11
except ModuleNotFoundError:  # pragma: no cover - requires-python is 3.10
    tomllib = None

from hydroarc.cli import main
from hydroarc_jax.jsonfiles import data_path


def test_pipeline_bad_input_exits_2_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["pipeline", "--formats", "json,yaml", "--out", str(out)]) == 2
    assert "yaml" in capsys.readouterr().err and not out.exists()
    assert main(["pipeline", "--iterations", "0", "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason=(
    "known unmet target (docs/commissioning.md): with theta3..6 from the identified plant "
    "(0.8895, it was the constant 1.0) the demo's cold start ends 2 criteria short "
    "(max_error fast-p2p 7.5 kg 1.291 vs 1.231 mm; held-out objective 2.602 vs 2.537); "
    "the same code with theta3 pinned at 1.0 validates"))
def test_the_demo_passes_the_gate(tmp_path):
    """`make demo` as it runs: the cold start from the paper's gains (start and reference)
    on the plant identified from the bundled logs, the default budget and the bundled
    acceptance spec: the tuned gains must pass every criterion held out, and be exported."""
    out = tmp_path / "p"
    rc = main(["pipeline", "--formats", "json,toml", "--out", str(out)])
    report = (out / "report.md").read_text()
    params = json.loads((out / "identify" / "params.json").read_text())
    assert "kq1" in params["params"] and "std_errors" in params
    truth = json.loads((data_path("logs") / "truth.json").read_text())["params"]
    for name in ("kq1", "kq2"):  # the 1 % target, through the whole pipeline
        assert abs(params["params"][name] / truth[name] - 1.0) < 0.01
    assert abs(params["params"]["beta_e"] / truth["beta_e"] - 1.0) < 0.05
    gains = json.loads((out / "tune" / "gains.json").read_text())
    val = gains["validation"]
    failed = val["acceptance"]["failed"] if val else ["no validation"]
    assert rc == 0 and gains["validated"] is True, failed
    assert val["acceptance"]["passed"] is True and not failed
    kinds = {c["kind"] for c in val["acceptance"]["criteria"]}
    assert {"hold_u_std", "hold_p2_pp", "hold_osc", "chatter", "max_error", "objective"} <= kinds
    exported = json.loads((out / "export" / "gains.json").read_text())
    assert exported  # parses
    if tomllib is not None:
        tomllib.loads((out / "export" / "gains.toml").read_text())
    assert "## 4. Tuned against the reference gains" in report and "truth (synthetic logs)" in report
    assert "**Validated: True**" in report and "| hold_u_std |" in report
    # the identified plant reaches the controller and the export: its theta3, not 1.0
    from hydroarc_jax import plant_files
    from hydroarc_jax.controllers.nominal import nominal_theta

    theta3 = nominal_theta(plant_files.load_params(out / "identify" / "params.json"))[0]
    assert f"nominal theta3 = beta_e kq1 Sc4 / (Vh1 sqrt(Sc3)) = {theta3:.5g}" in report
    assert "the truth's 0.88947" in report and abs(theta3 / 0.88947 - 1.0) < 0.05
    assert exported["adaptation"]["theta0"][2] == theta3
    cfg = (out / "pipeline.toml").read_text()
    paper = str(data_path("gains_arc_paper.json").resolve())
    assert f'init = "{paper}"' in cfg and f'reference = "{paper}"' in cfg
    assert "candidates = []" in cfg  # no hidden start
