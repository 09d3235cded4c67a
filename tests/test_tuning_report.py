"""What a tuning run reports: history.csv's columns (each once), the progress bar's best
(the start counted as a candidate, so it equals the summary's), and the three summary lines
(training objective, training feasibility, held-out objective), each saying what it is."""

import numpy as np

from tuning.cma_search import cma_search
from tuning.tune import TuneResult, history_csv, summary_lines
from tuning.validate import ValidationReport


def _quadratic(centre):
    def evaluate(thetas, rows=None):
        thetas = np.asarray(thetas)
        f = np.sum((thetas - centre) ** 2, axis=1)
        g = (thetas[:, :1] - 10.0)  # always met
        return {"f": f, "g": g, "diverged": np.zeros(len(thetas))}
    return evaluate


def test_history_columns_are_unique():
    rows = [{"iteration": 0, "search": 0, "loss": 1.0, "best_loss": 1.0, "kp": 19.0},
            {"iteration": 1, "phase": "polish", "loss": 0.5, "objective": 0.5, "kp": 20.0}]
    header = history_csv(rows, ["kp"]).splitlines()[0].split(",")
    assert len(header) == len(set(header)), header
    assert header[0] == "iteration" and header[-1] == "kp"


def test_a_start_no_point_beats_is_the_best_everywhere():
    seen = []
    # the start sits at the optimum: no sampled point beats it
    r = cma_search(_quadratic(np.zeros(2)), np.zeros(2), -np.ones(2) * 5, np.ones(2) * 5,
                   generations=3, popsize=4, sigma0=0.5, start=(0.0, np.array([-10.0])),
                   callback=seen.append)
    assert r.best_generation[0] == -1 and r.best_f[0] == 0.0
    assert [row["best_loss"] for row in seen] == [0.0, 0.0, 0.0]  # what the bar shows
    np.testing.assert_array_equal(r.best_theta[0], np.zeros(2))


def test_the_bar_best_is_the_returned_point():
    seen = []
    r = cma_search(_quadratic(np.ones(2)), np.zeros(2), -np.ones(2) * 5, np.ones(2) * 5,
                   generations=4, popsize=6, sigma0=0.5, start=(2.0, np.array([-10.0])),
                   callback=seen.append)
    assert r.best_generation[0] >= 0 and seen[-1]["best_loss"] == r.best_f[0] < 2.0
    assert r.best_g[0].shape == (1,)


def _result(validated=True):
    val = ValidationReport(validated=validated, reasons=[], loss_tuned=2.5, loss_initial=2.7,
                           tuned={}, initial={},
                           change={}, acceptance={"summary": {"chatter": {"checked": 3,
                                                                          "failed": 0 if validated else 1},
                                                              "max_error": {"checked": 5,
                                                                            "failed": 0}}})
    return TuneResult(controller="arc1", gains=None, initial_gains=None, tuned={}, initial={},
                      history=[], initial_loss=2.632, final_loss=2.637, best_iteration=3,
                      validation=val, provenance={"reference_gains": "paper.json"},
                      constraints={"chatter[sine]": -0.2, "saturation[fast-p2p]": 0.03},
                      reference_loss=2.7, scenario_count=45)


def test_summary_lines_say_what_each_number_is():
    obj, feas, held = summary_lines(_result())
    assert obj.startswith("training objective") and "45 training rollouts" in obj
    assert "start 2.632 -> tuned 2.637 (+0.2 %)" in obj and "reference 2.7" in obj
    assert feas.startswith("training feasibility") and "1 of 2 met" in feas
    assert "saturation[fast-p2p] +0.030" in feas and "exceeded" in feas
    assert held.startswith("held-out objective") and "reference 2.7 -> tuned 2.5" in held
    assert "validated: yes (8 of 8 criteria pass)" in held
    held_bad = summary_lines(_result(validated=False))[2]
    assert "validated: no (7 of 8 criteria pass)" in held_bad
