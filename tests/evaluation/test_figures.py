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
