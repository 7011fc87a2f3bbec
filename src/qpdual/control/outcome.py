"""One safety outcome per run: every reason a run was refused or stopped, recorded once.

A closed-loop run ends in exactly one of three ways:

- **refused** before it moves (:class:`RunRefused`): a phase target out of reach, a load
  the grasp cannot hold, ...; the exception names the task field at fault and its
  ``reason`` is one of :data:`REFUSAL_REASONS`;
- **stopped** safely while running (:class:`SafeStop`, in the run's metadata as
  ``extra["safe_stop"]``), the first reason only, with its time, phase and culprits; its
  ``reason`` is one of :data:`STOP_REASONS`;
- **completed**: neither of the above (the metrics then say how well).

The printed report, ``metrics.json``, the campaign row and the campaign summary all read
the same record, so a stop is never hidden and never blamed on a skill that did not cause
it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: Why a running closed loop stopped, and what each means.
STOP_REASONS: dict[str, str] = {
    "solver_failure": "the QP solver returned no usable solution, also for the softened retry: "
                      "the controller braked to rest (SAFE_STOP)",
    "infeasible": "the QP was infeasible with the closed chain even softened: the controller braked "
                  "to rest (SAFE_STOP)",
    "controller_safe_stop": "the controller returned SAFE_STOP for another cause (see the culprits)",
    "unreachable": "a hand stayed out of reach of its reference (TRACKING_DEGRADED) too long",
    "slip": "the parcel slipped in the palms beyond the slip limit",
    "dropped": "the parcel fell out of the grasp",
    "obstacle_contact": "an obstacle touched the robot or the parcel",
    "stale_joint_states": "the robot's joint states stopped arriving (older than the watchdog's limit): "
                          "the controller stopped commanding (ROS 2 transport)",
    "remote_stop": "the task was stopped from outside (a stop request to the controller, or the "
                   "controller over the transport stopped commanding)",
}
#: Why a run was refused before it started.
REFUSAL_REASONS: dict[str, str] = {
    "unreachable_start": "the pre-grasp posture at the parcel's start is out of the robot's reach",
    "unreachable_goal": "a phase target (the goal, the place or retreat pose) is out of reach",
    "grasp_too_weak": "the parcel's weight needs more squeeze than the arms can press",
    "solver_failure": "the QP solver failed while the start posture or a target's reach was checked",
    "invalid_task": "the task cannot be run as written",
    "unsupported_by_backend": "the controller backend cannot honour the task (e.g. PlaCo keeps "
                              "no obstacle clearance)",
}


@dataclass(frozen=True)
class SafeStop:
    """A safe stop: ``reason`` (a key of :data:`STOP_REASONS`), time ``t`` (s) and
    ``phase`` when it happened, a human-readable ``detail`` and the ``culprits`` (the
    controller's constraint or task names, when the controller named them)."""

    reason: str
    t: float
    phase: str
    detail: str = ""
    culprits: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.reason not in STOP_REASONS:
            raise ValueError(f"reason: expected one of {sorted(STOP_REASONS)}, got {self.reason!r}")

    def to_json(self) -> dict[str, Any]:
        return {"reason": self.reason, "t": float(self.t), "phase": self.phase, "detail": self.detail,
                "culprits": list(self.culprits)}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> "SafeStop":
        return cls(reason=str(doc["reason"]), t=float(doc["t"]), phase=str(doc.get("phase", "")),
                   detail=str(doc.get("detail", "")), culprits=tuple(doc.get("culprits", ())))


class RunRefused(ValueError):
    """The closed loop refuses a task before moving the robot.

    ``reason``: a key of :data:`REFUSAL_REASONS`; ``source``: the task file; ``field``: the
    task field at fault (e.g. ``"goal.position"``). The message names all three."""

    def __init__(self, source: str, field: str, reason: str, message: str) -> None:
        if reason not in REFUSAL_REASONS:
            raise ValueError(f"reason: expected one of {sorted(REFUSAL_REASONS)}, got {reason!r}")
        self.source, self.field, self.reason = source, field, reason
        super().__init__(f"{source}: field '{field}': {message}")
