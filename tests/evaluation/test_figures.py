"""``qpdual figures``: the paper's figures regenerated from the skill library."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from qpdual.errors import InputError
from qpdual.evaluation.figures import avoidance_styles, write_figures
from qpdual.skills.bundled import ensure_library


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return ensure_library(tmp_path_factory.mktemp("skills"), ["pick_and_place", "avoid_conservative", "avoid_reckless"])


def test_main_result_is_written_as_png_svg_and_a_caption_with_the_roll_outs_numbers(library, tmp_path):
    (files,) = write_figures(tmp_path, library.folder, only=["fig:main_result"])
    assert files.png.name == "fig_main_result.png" and files.svg.name == "fig_main_result.svg"
    width, height = Image.open(files.png).size
    assert width >= 1000 and height >= 700  # 3-D view plus three projections
    svg = files.svg.read_text(encoding="utf-8")
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    caption = files.caption.read_text(encoding="utf-8")
    assert caption.startswith("fig:main_result")
    errors = {line.split(":")[0]: float(line.split("final error ")[1].split(" mm")[0])
              for line in caption.splitlines() if "final error" in line}
    assert set(errors) == {"demonstration", "new_goal", "new_goal_obstacle"}
    # the obstacle roll-out settles on its goal (it hooked 8 mm off while w_oa stayed on)
    assert max(errors.values()) < 1.0


def test_the_learned_styles_reproduce_their_demonstrations_and_keep_their_distances(library):
    reckless, conservative = avoidance_styles(library)
    for s in (reckless, conservative):
        assert s.rms_error < 0.006  # learned behaviour within 6 mm RMS of the preprocessed demonstration
        assert s.plane_demo.shape[1] == 2 and s.plane_learned.shape[1] == 2
    near = lambda s: np.min(np.linalg.norm(s.filtered - s.obstacle, axis=1))  # noqa: E731
    assert near(conservative) > near(reckless) + 0.02  # the conservative style keeps >2 cm further away
    # the raw data is noisier than the preprocessed data (the point of panels c-d)
    assert np.std(np.diff(reckless.raw[:, 0])) > 3 * np.std(np.diff(reckless.filtered[:, 0]))


def test_an_unknown_figure_label_is_refused_naming_the_labels(tmp_path, library):
    with pytest.raises(InputError, match="fig_main_result"):
        write_figures(tmp_path, library.folder, only=["fig:nope"])


def test_a_demonstration_without_a_goal_is_drawn_to_the_goal_learning_fits(library, tmp_path):
    """The bundled reckless demonstration with its goal removed and the hand drifting 10 mm
    after tau (settling): the figure rolls the learned skill out to the fitted goal (as
    learning does), not to the drifted last sample, so it still reproduces the demonstration."""
    from qpdual.evaluation.figures import avoidance_style
    from qpdual.skills.demonstrations import load_demonstration, save_demonstration
    from qpdual.skills.demonstrator import minimum_jerk
    from qpdual.skills.make_bundled_demos import bundled_demonstration

    demo = load_demonstration(bundled_demonstration("obstacle_reckless.npz"))
    t = demo.t - demo.t[0]
    tau = float(demo.metadata.get("tau_s", library.load("pick_and_place").demo_tau))
    ramp = minimum_jerk(np.clip((t - tau) / max(t[-1] - tau, 1e-9), 0.0, 1.0))
    meta = {k: v for k, v in demo.metadata.items() if k != "goal"}
    drifted = demo.with_position(demo.position + 0.010 * ramp[:, None] * np.array([0.0, 0.0, 1.0]), metadata=meta)
    path = tmp_path / "reckless_no_goal.npz"
    save_demonstration(path, drifted)
    style = avoidance_style("reckless", path, library.load("pick_and_place"), library.load("avoid_reckless"))
    # what the figure drew before: the roll-out to the drifted last sample (given as the goal)
    last = drifted.with_position(drifted.position, metadata={**meta, "goal": drifted.position[-1].tolist()})
    save_demonstration(tmp_path / "last.npz", last)
    to_last = avoidance_style("reckless", tmp_path / "last.npz", library.load("pick_and_place"),
                              library.load("avoid_reckless"))
    # the rms includes the 10 mm of drift the skill does not follow after tau
    assert style.rms_error < 0.0045 and style.rms_error < to_last.rms_error - 0.001, (style.rms_error, to_last.rms_error)


def test_icub_results_on_the_official_model_renders_its_meshes_and_names_it(library, tmp_path):
    """fig:icub_results with ``robot="icub-official"`` (``qpdual figures --robot icub-official``,
    the README's thumbnail): both closed-loop runs succeed, the caption names the model, and
    the rendered frames (the top row) show the official iCub's red shells, which the
    capsule model does not have."""
    (files,) = write_figures(tmp_path, library.folder, only=["fig:icub_results"], robot="icub-official")
    caption = files.caption.read_text(encoding="utf-8")
    assert caption.startswith("fig:icub_results - the iCub (MuJoCo model icub-official: the official model's meshes)")
    assert "(a) pick_and_raise: SUCCESS" in caption and "(b) pick_and_raise_obstacle: SUCCESS" in caption
    image = np.asarray(Image.open(files.png).convert("RGB")).astype(int)
    top = image[: int(0.35 * image.shape[0])]  # titles and the rendered frames; the plots (and their red lines) are below
    r, g, b = top[..., 0], top[..., 1], top[..., 2]
    shell = (r > 90) & (r > 2.5 * g) & (r > 2.5 * b)  # the meshes' red (0.64, 0.14, 0.11), shaded
    assert shell.mean() > 0.01  # 2.7 % here; 0 with the capsule model
    assert 50_000 < files.png.stat().st_size < 300_000  # small enough for a README thumbnail
