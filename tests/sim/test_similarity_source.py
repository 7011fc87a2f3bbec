"""The run's similarity is measured against what the library's skill was taught from."""

from __future__ import annotations

from qpdual.cli import main
from qpdual.evaluation import compute_metrics
from qpdual.sim.runner import run_task
from qpdual.skills.demonstrations import load_demonstration
from qpdual.skills.library import SkillLibrary
from qpdual.skills.make_bundled_demos import bundled_demonstration
from qpdual.skills.preprocessing import preprocess


def test_a_retaught_task_skill_is_judged_against_its_own_demonstrations_not_the_bundled_one(tmp_path, capsys):
    """``pick_and_place`` retaught from the raise demonstration: the report's similarity is
    the one against that skill's stored demonstrations (its spread), exactly, not the one
    against the bundled sideways demonstration it no longer comes from."""
    library = tmp_path / "skills"
    raise_demo = str(bundled_demonstration("pick_and_raise.csv"))
    assert main(["learn", "dmp", raise_demo, "--library", str(library), "--name", "pick_and_place", "-q"]) == 0
    capsys.readouterr()
    outcome = run_task("pick_and_place", library, plots=False)
    reported = outcome.metrics["similarity_kl"].value
    log, goal = outcome.result.log, outcome.result.task.goal.position
    taught = SkillLibrary(library, create=False).spread("pick_and_place").trajectories()
    assert reported == compute_metrics(log, demonstration=taught, similarity_goal=goal)["similarity_kl"].value
    bundled, _ = preprocess(load_demonstration(bundled_demonstration("pick_and_place.csv")), cutoff_hz=5.0)
    against_bundled = compute_metrics(log, demonstration=bundled, similarity_goal=goal)["similarity_kl"].value
    assert abs(reported - against_bundled) > 0.1 * max(reported, against_bundled)
