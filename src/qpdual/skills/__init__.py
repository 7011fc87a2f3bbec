"""Learning stage: primitive skills from demonstrations (Pairet et al. 2018, "Skill Dynamics",
"Obstacle Avoidance", "Grasp Maintenance").

- :mod:`~qpdual.skills.demonstrations`: file format (CSV/NPZ), loader, :class:`DemonstrationError`
- :mod:`~qpdual.skills.preprocessing`: outliers, low-pass, PCA plane, derivatives
- :mod:`~qpdual.skills.dmp`: position DMPs (``eq:dmp_1_c``, ``eq:canonicalsystem``, ``eq:dmp_rbf``)
- :mod:`~qpdual.skills.quaternion_dmp`: orientation DMPs (Ude 2014), :class:`PoseDMP`
- :mod:`~qpdual.skills.obstacle_avoidance`: ``eq:oa_main``, ``eq:oa_original``, ``eq:oa_complete_learning``
- :mod:`~qpdual.skills.grasp_maintenance`: ``eq:grasp_m``, ``eq:grasp_m_d``
- :mod:`~qpdual.skills.library`: :class:`SkillLibrary` (JSON + NPZ, see ``FORMAT.md``)
- :mod:`~qpdual.skills.spread`: the demonstrations' spread stored with a skill (for the similarity)
- :mod:`~qpdual.skills.demonstrator`: synthetic, seeded demonstrations
"""

from qpdual.skills.demonstrations import (
    DEFAULT_LIMITS,
    Demonstration,
    DemonstrationError,
    DemonstrationLimits,
    load_demonstration,
    save_demonstration,
)
from qpdual.skills.dmp import DMP, Coupling, learn_dmp
from qpdual.skills.grasp_maintenance import (
    DistanceGraspSkill,
    ForceGraspSkill,
    learn_distance_grasp,
    learn_force_grasp,
)
from qpdual.skills.library import LibraryError, SkillLibrary
from qpdual.skills.obstacle_avoidance import (
    ObstacleAvoidance,
    ObstacleAvoidanceFit,
    ObstacleCoupling,
    learn_obstacle_avoidance,
    min_clearance,
)
from qpdual.skills.quaternion_dmp import (
    PoseDMP,
    QuaternionDMP,
    learn_pose_dmp,
    learn_quaternion_dmp,
)
from qpdual.skills.spread import DemonstrationSpread

__all__ = [
    "Coupling", "DEFAULT_LIMITS", "DMP", "Demonstration", "DemonstrationError", "DemonstrationLimits",
    "DemonstrationSpread", "DistanceGraspSkill", "ForceGraspSkill",
    "LibraryError", "ObstacleAvoidance", "ObstacleAvoidanceFit", "ObstacleCoupling", "PoseDMP", "QuaternionDMP",
    "SkillLibrary", "learn_distance_grasp", "learn_dmp", "learn_force_grasp", "learn_obstacle_avoidance",
    "learn_pose_dmp", "learn_quaternion_dmp", "load_demonstration", "min_clearance", "save_demonstration",
]
