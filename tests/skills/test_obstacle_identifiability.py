"""Honest obstacle-style learning (issue 15, item 2): how well gamma and beta are determined,
no optimiser bound returned silently, and among equally good fits no steering more abrupt than
the demonstration's. Synthetic, seeded demonstrations."""

from __future__ import annotations

import json

import numpy as np
import pytest

from qpdual.cli import main
from qpdual.skills.demonstrations import save_demonstration
from qpdual.skills.demonstrator import SyntheticDemonstrator
from qpdual.skills.dmp import learn_dmp
from qpdual.skills.obstacle_avoidance import learn_obstacle_avoidance
from qpdual.skills.preprocessing import preprocess

OBSTACLE = np.array([0.31, 0.0, 0.12])


def test_a_clean_demonstration_bounds_gamma_and_keeps_the_least_squares_fit():
    demo, true, reference = SyntheticDemonstrator(0).obstacle_avoidance("conservative", OBSTACLE)
    fit = learn_obstacle_avoidance(demo, reference)
    report = fit.diagnostics["identifiability"]
    assert report["bounded"] and fit.diagnostics["at_bound"] == [] and "warning" not in fit.diagnostics
    good = report["equally_good"]
    assert good["gamma_min"] <= fit.gamma <= good["gamma_max"] and good["gamma_max"] / good["gamma_min"] <= 4.0
    assert report["selected_by"] == "least squares"
    assert fit.gamma == pytest.approx(true.gamma, rel=0.05) and fit.beta == pytest.approx(true.beta, rel=0.05)
    # the clearance-equivalent set holds the fit, and the demonstration's clearance is measured right
    clear = report["clearance_equivalent"]
    assert clear["count"] >= 1 and clear["gamma_min"] <= fit.gamma <= clear["gamma_max"]
    assert report["clearance_selected_m"] == pytest.approx(clear["demonstration_clearance_m"], rel=0.03)
    # on noise-free data the steering yardstick agrees with the demonstrator's own (same model)
    assert report["steering_peak_selected_mps2"] == pytest.approx(report["steering_peak_demonstration_mps2"], rel=0.1)


def test_the_profile_follows_the_cost_valley_and_its_minimum_is_the_fit():
    demo, _, reference = SyntheticDemonstrator(1).obstacle_avoidance("reckless", OBSTACLE)
    fit = learn_obstacle_avoidance(demo, reference)
    profile = fit.diagnostics["identifiability"]["profile"]
    rms = np.array([p["rms_m"] for p in profile])
    gammas = np.array([p["gamma"] for p in profile])
    assert np.all(np.diff(gammas) > 0) and len(profile) == 9
    best = int(np.argmin(rms))
    assert gammas[best] == pytest.approx(fit.gamma, rel=0.01)
    assert rms[0] > 1.5 * rms[best] and rms[-1] > 1.05 * rms[best]  # rises on both sides


@pytest.mark.parametrize("seed", [101, 103])
def test_noisy_reckless_demonstrations_report_an_unbounded_gamma_and_never_return_the_bound(seed):
    """2 mm noise, obstacle-free reference learned from its own noisy reach (seeds where the
    least-squares fit runs to gamma = 1e5 or near it, 30x the demonstrator's 3000)."""
    demonstrator = SyntheticDemonstrator(seed)
    free = demonstrator.reach(noise_std=0.002)
    demo, _, _ = demonstrator.obstacle_avoidance("reckless", OBSTACLE, noise_std=0.002)
    fit = learn_obstacle_avoidance(preprocess(demo, cutoff_hz=5.0)[0], learn_dmp(preprocess(free)[0]))
    report = fit.diagnostics["identifiability"]
    assert not report["bounded"] and report["equally_good"]["open_above"]
    assert report["equally_good"]["gamma_max"] / report["equally_good"]["gamma_min"] >= 8
    assert fit.gamma < 1e5 * 0.999  # never the bound itself
    if fit.diagnostics["at_bound"]:
        assert fit.diagnostics["at_bound"] == ["gamma upper"]
        assert "optimiser's bound gamma upper (100000)" in fit.diagnostics["warning"]
        assert report["selected_by"] != "least squares"
    assert report["rms_selected_m"] <= (1 + report["rms_tolerance"]) * report["best_rms_m"]


def test_a_fit_stopped_at_the_bound_is_flagged_in_qpdual_learn_json_and_an_interior_equal_fit_returned(tmp_path, capsys):
    from qpdual.skills.make_bundled_demos import bundled_demonstration

    lib = tmp_path / "lib"
    args = ["learn", "obstacle_avoidance", str(bundled_demonstration("obstacle_reckless.npz")), "--reference",
            str(bundled_demonstration("pick_and_place.csv")), "--library", str(lib), "--gamma-max", "300"]
    # the demonstrator's gamma is 3000: a search box up to 300 must end on its edge
    assert main([*args, "--name", "avoid", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    diagnostics = report["diagnostics"]
    assert diagnostics["at_bound"] == ["gamma upper"]
    assert "optimiser's bound gamma upper (300)" in diagnostics["warning"]
    assert diagnostics["least_squares_gamma"] == pytest.approx(300.0, rel=1e-3)
    identifiability = diagnostics["identifiability"]
    assert identifiability["equally_good"]["open_above"] and not identifiability["bounded"]
    # an equally good fit inside the box is returned instead, and the result says why
    assert report["parameters"]["gamma"] < 300.0 * 0.999
    assert "at a bound" in identifiability["selected_by"]
    assert identifiability["rms_selected_m"] <= (1 + identifiability["rms_tolerance"]) * identifiability["best_rms_m"]
    # the text output says it too
    assert main([*args, "--name", "avoid2"]) == 0
    out = capsys.readouterr().out
    assert "WARNING: the least-squares fit stopped at the optimiser's bound" in out and "not bounded" in out


def test_a_fit_at_the_bound_with_no_equal_fit_inside_returns_the_bound_and_says_so():
    demonstrator = SyntheticDemonstrator(5)
    demo, _, reference = demonstrator.obstacle_avoidance("reckless", OBSTACLE)
    fit = learn_obstacle_avoidance(demo, reference, gamma_bounds=(1.0, 300.0))
    assert fit.diagnostics["at_bound"] == ["gamma upper"] and "warning" in fit.diagnostics
    identifiability = fit.diagnostics["identifiability"]
    if fit.gamma >= 300.0 * 0.999:  # nothing inside was as good: the bound, flagged
        assert identifiability["selected_by"] == "least squares"
    else:
        assert "at a bound" in identifiability["selected_by"]
