"""The pipeline's options: flags, the TOML config (unknown keys refused, the written config
repeats the run), the defaults (start: the controller's bundled gains; reference: the start),
and what reaches the tuning. The stages are stubbed: no rollout runs here."""

import json

import pytest

from hydroarc.cli import main
from hydroarc.pipeline_config import CONFIG_FILE, PipelineConfig
from hydroarc_jax import gains_files, jsonfiles, plant_files


class _TuningCalled(Exception):
    pass


class _Ident:
    status, reasons, warnings, std_errors = "ok", [], [], {}

    @property
    def params(self):
        return plant_files.load_params()

    def save(self, path):
        plant_files.save_params(path, plant_files.load_params())

    def write_report(self, folder):
        pass


@pytest.fixture
def stubbed(monkeypatch):
    """identify returns the bundled plant, run_tuning records its arguments and stops."""
    import identification
    import tuning.tune

    calls = []

    def run_tuning(*a, **k):
        calls.append((a, k))
        raise _TuningCalled

    monkeypatch.setattr(identification, "identify", lambda logs: _Ident())
    monkeypatch.setattr(tuning.tune, "run_tuning", run_tuning)
    return calls


def _run(calls, **kw):
    from hydroarc.pipeline import run_pipeline

    with pytest.raises(_TuningCalled):
        run_pipeline(log=None, progress=False, **kw)
    a, k = calls[-1]
    controller, params, init, scen, opt, ck, val = a
    return dict(controller=controller, init=init, scen=scen, opt=opt, val=val,
                candidates=k.get("candidates"))


def test_defaults_start_from_the_paper_gains_and_judge_against_the_start(tmp_path, stubbed):
    got = _run(stubbed, out_dir=tmp_path / "p")
    paper = str(jsonfiles.data_path("gains_arc_paper.json"))
    assert got["init"] == paper and got["val"].reference_gains == paper
    # the bundled tuned gains are never a hidden start; the one derived candidate is the
    # start itself with the standstill schedule on, and it says so
    (gains, label), = got["candidates"]
    assert "standstill schedule" in label and float(gains.gamma_hold) == 0.05
    paper_gains = gains_files.load_gains(paper, "arc1")[1]
    assert gains_files.gains_document("arc1", gains._replace(gamma_hold=1.0)) == \
        gains_files.gains_document("arc1", paper_gains)
    assert got["scen"].payloads_kg == (0.0, 7.5, 22.5, 37.5, 45.0)  # the gate's grid
    cfg = PipelineConfig.load(tmp_path / "p" / CONFIG_FILE)
    assert cfg.init == paper and cfg.reference == paper and cfg.candidates == ()
    assert cfg.payloads_kg == (0.0, 7.5, 22.5, 37.5, 45.0) and cfg.schedule_start is True
    assert cfg.logs == (str(jsonfiles.data_dir() / "logs"),)


def test_every_argument_reaches_the_run(tmp_path, stubbed):
    spec = tmp_path / "acc.json"
    doc = json.loads(jsonfiles.data_path("acceptance.json").read_text())
    doc["standstill"]["hold_u_std_max_V"] = 0.3
    spec.write_text(json.dumps(doc))
    tuned = str(jsonfiles.data_path("gains_arc1_tuned.json"))
    got = _run(stubbed, out_dir=tmp_path / "p", init_gains=tuned,
               reference_gains=jsonfiles.data_path("gains_arc_paper.json"), candidates=[tuned],
               acceptance=spec, iterations=7, popsize=6, sigma0=0.2, cma_seed=5,
               tuned=["kp", "k2s"], payloads_kg=[0.0, 45.0], seeds=2,
               experiments=["fast-p2p"], horizon_s=2.0, horizons="")
    assert got["init"] == tuned and got["candidates"] == [(tuned, tuned)]  # no schedule:
    # the start already runs it
    assert got["val"].reference_gains == str(jsonfiles.data_path("gains_arc_paper.json"))
    o, s = got["opt"], got["scen"]
    assert (o.iterations, o.popsize, o.sigma0, o.seed, o.tuned) == (7, 6, 0.2, 5, ("kp", "k2s"))
    assert o.limits.hold_u_std_V == pytest.approx(0.9 * 0.3)  # derived from --accept
    assert (s.payloads_kg, s.seeds, s.experiments, s.horizon_s) == ((0.0, 45.0), (0, 1),
                                                                   ("fast-p2p",), 2.0)
    assert got["val"].acceptance.standstill.hold_u_std_max_V == 0.3


def test_in_memory_gains_are_saved_so_the_config_names_files(tmp_path, stubbed):
    gains = gains_files.load_gains(jsonfiles.data_path("gains_arc1_tuned.json"), "arc1")[1]
    got = _run(stubbed, out_dir=tmp_path / "p", init_gains=gains)
    assert got["init"] == str((tmp_path / "p" / "inputs" / "init_gains.json").resolve())
    again = gains_files.load_gains(got["init"], "arc1")[1]
    assert gains_files.gains_document("arc1", again) == gains_files.gains_document("arc1", gains)


def test_the_written_config_repeats_the_run(tmp_path, stubbed):
    first = _run(stubbed, out_dir=tmp_path / "a", iterations=3, sigma0=0.17,
                 payloads_kg=[0.0, 7.5, 45.0],
                 candidates=[jsonfiles.data_path("gains_arc1_tuned.json")])
    written = PipelineConfig.load(tmp_path / "a" / CONFIG_FILE)
    second = _run(stubbed, config=tmp_path / "a" / CONFIG_FILE, out_dir=tmp_path / "b")
    for k in ("controller", "init"):
        assert first[k] == second[k], k
    assert [c[1] for c in first["candidates"]] == [c[1] for c in second["candidates"]]
    assert first["opt"] == second["opt"] and first["scen"] == second["scen"]
    assert first["val"].reference_gains == second["val"].reference_gains
    rewritten = PipelineConfig.load(tmp_path / "b" / CONFIG_FILE)
    assert rewritten == PipelineConfig(**{**written.to_dict(), "out": str(tmp_path / "b")})


def test_config_round_trip_is_exact(tmp_path):
    cfg = PipelineConfig(out=str(tmp_path / "o"), iterations=9, sigma0=0.1 + 0.2,
                         payloads_kg=(0.0, 7.5),
                         candidates=("/x/a.json",), force=True, horizons="sine=full")
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml())
    assert PipelineConfig.load(path) == cfg  # 0.30000000000000004 reads back bit for bit


def test_config_relative_paths_are_taken_from_its_folder(tmp_path):
    (tmp_path / "c.toml").write_text('init = "g/start.json"\nlogs = ["logs"]\n')
    cfg = PipelineConfig.load(tmp_path / "c.toml")
    assert cfg.init == str(tmp_path.resolve() / "g" / "start.json")
    assert cfg.logs == (str(tmp_path.resolve() / "logs"),)


@pytest.mark.parametrize("text, needle", [
    ("iteratons = 60\n", "iteratons"),
    ("iterations = \"sixty\"\n", "iterations"),
    ("payloads_kg = [0, \"x\"]\n", "payloads_kg"),
    ("sigma0 = true\n", "sigma0"),
    ("iterations = \n", "TOML"),
    ('format = "other"\n', "format"),
])
def test_bad_config_exits_2_naming_the_key_and_writes_nothing(tmp_path, capsys, text, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    out = tmp_path / "p"
    assert main(["pipeline", "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and "c.toml" in err and not out.exists()


def test_flags_override_the_config(tmp_path):
    from hydroarc.cli import build_parser
    from hydroarc.pipeline_cmd import config_from_args

    cfg = tmp_path / "c.toml"
    cfg.write_text("iterations = 60\nsigma0 = 0.2\nformats = [\"json\"]\n")
    args = build_parser().parse_args(["pipeline", "--config", str(cfg), "--iterations", "40",
                                      "--formats", "json,c-controller"])
    got = config_from_args(args)
    assert got.iterations == 40 and got.sigma0 == 0.2  # the flag wins, the rest is the file's
    assert got.formats == ("json", "c-controller")


@pytest.mark.parametrize("argv, needle", [
    (["--init", "nope.json"], "nope.json"),
    (["--reference", "nope.json"], "nope.json"),
    (["--candidates", "nope.json"], "nope.json"),
    (["--accept", "nope.json"], "nope.json"),
    (["--formats", "json,yaml"], "yaml"),
    (["--tune", "kp,zz"], "zz"),
    (["--popsize", "1"], "popsize"),
])
def test_bad_flags_exit_2_and_write_nothing(tmp_path, capsys, argv, needle):
    out = tmp_path / "p"
    assert main(["pipeline", *argv, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err and not out.exists()


def test_the_report_separates_training_feasibility_and_held_out(tmp_path):
    """report.md: the three numbers on their own lines, and the gains against the start and
    the reference."""
    from hydroarc.pipeline import PipelineResult, pipeline_markdown
    from tuning.tune import TuneResult
    from tuning.validate import ValidationReport

    paper = gains_files.load_gains(jsonfiles.data_path("gains_arc_paper.json"), "arc1")[1]
    val = ValidationReport(validated=True, reasons=[], loss_tuned=2.5, loss_initial=2.7,
                           tuned={}, initial={}, change={},
                           acceptance={"summary": {"chatter": {"checked": 3, "failed": 0}}})
    res = TuneResult(controller="arc1", gains=paper, initial_gains=paper,
                     tuned={"kp": 30.0}, initial={"kp": 19.0}, history=[], initial_loss=2.6,
                     final_loss=2.4, best_iteration=5, validation=val,
                     provenance={"initial_gains": "start.json", "reference_gains": "ref.json"},
                     constraints={"chatter[sine]": -0.1}, initial_constraints={"chatter[sine]": 0.0},
                     reference_loss=2.65, scenario_count=45,
                     reference_gains=paper._replace(kp=20.0))
    out = tmp_path / "p"
    pr = PipelineResult(out_dir=out, params_file=out / "identify" / "params.json",
                        gains_file=out / "tune" / "gains.json", validated=True,
                        config=PipelineConfig())
    text = pipeline_markdown(pr, _Ident(), res, [])
    lines = text.splitlines()
    for head in ("- training objective", "- training feasibility", "- held-out objective"):
        assert sum(line.startswith(head) for line in lines) == 1, head
    assert "| kp | 19 | 20 | 30 | 1.58 | 1.5 |" in text  # start, reference, tuned, ratios
    assert "| chatter[sine] | +0.000 | -0.100 |" in text
    assert "Loss " not in text  # the old line that read as a contradiction


def _fake(controller, validated, held, failed=0):
    from types import SimpleNamespace

    val = SimpleNamespace(loss_tuned=held, validated=validated,
                          acceptance={"summary": {"max_error": {"checked": 9, "failed": failed}}})
    return SimpleNamespace(controller=controller, validated=validated, validation=val)


def test_auto_keeps_the_validated_controller_with_the_better_held_out_objective():
    from hydroarc.pipeline import pick_controller

    r, why = pick_controller({"arc1": _fake("arc1", True, 2.6), "arc1v": _fake("arc1v", True, 2.5)})
    assert r.controller == "arc1v" and "kept arc1v" in why and "2.6" in why
    r, why = pick_controller({"arc1": _fake("arc1", True, 2.6),
                              "arc1v": _fake("arc1v", False, 2.1, failed=2)})
    assert r.controller == "arc1" and "not validated (2 failed)" in why
    r, why = pick_controller({"arc1": _fake("arc1", False, 2.6, 3),
                              "arc1v": _fake("arc1v", False, 2.7, 1)})
    assert r.controller == "arc1v" and why.startswith("none validated")


def test_auto_starts_arc1v_from_the_machines_arc1_gains():
    from hydroarc.pipeline import arc1v_start
    from hydroarc_jax.params import ArcValveGains

    paper = gains_files.load_gains(jsonfiles.data_path("gains_arc_paper.json"), "arc1")[1]
    g = arc1v_start(paper)
    assert isinstance(g, ArcValveGains)
    for k in paper._fields:
        assert getattr(g, k) == getattr(paper, k), k
    assert (g.k4, g.deriv_hz) == (ArcValveGains().k4, ArcValveGains().deriv_hz)


def test_auto_is_a_controller_choice(tmp_path, stubbed):
    """auto reads the start and the reference as ARC1 gains (what the machine runs)."""
    from hydroarc.pipeline import run_pipeline

    with pytest.raises(_TuningCalled):
        run_pipeline(log=None, progress=False, out_dir=tmp_path / "p", controller="auto")
    a, _ = stubbed[-1]
    assert a[0] == "arc1"  # ARC1 first, from the paper's gains
    assert PipelineConfig.load(tmp_path / "p" / CONFIG_FILE).controller == "auto"
