"""qpdual: learned primitive skills for dual-arm manipulation, executed by a QP controller.

Stages (one subpackage each):

- :mod:`qpdual.skills`     learning: DMPs, obstacle avoidance, grasp maintenance, library
- :mod:`qpdual.dual_arm`   the grasp matrix and the merge of skills (``eq:merge``)
- :mod:`qpdual.control`    QP tasks, constraints, backends and the embeddable controller
- :mod:`qpdual.sim`        MuJoCo scene and closed loop (the only MuJoCo importer)
- :mod:`qpdual.evaluation` metrics, similarity to the demonstrations, reports
"""

__version__ = "0.1.0"
