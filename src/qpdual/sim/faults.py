"""Faults injected into a closed-loop run: force-sensor faults, pushes, solver failures.

A fault is a typed, validated dataclass; a task file lists them under ``faults:`` and the
command line takes one per ``--fault 'KIND: {...}'`` (one YAML mapping each,
``yaml.safe_load``)::

    faults:
      - force_dropout: {probability: 0.3}                  # per reading and palm: lost (NaN)
      - force_loss: {start: 2.0, duration: 0.5, palms: both}   # left | right | both: lost
      - force_noise: {std: 1.0}                            # N, zero-mean Gaussian, per palm
      - force_bias: {N: 3.0}                               # N, or per palm {left: -2, right: 2}
      - push: {body: parcel, force: [0.0, 0.0, -30.0], start: 2.5, duration: 0.2}
                                                           # parcel | left_forearm | right_forearm
      - solver_failure: {start: 2.5, duration: 0.5}        # every QP solve fails in the window

Times in s since the start of the run, forces in N (root_link = world axes: x backward,
y right, z up). Any number may instead be a range ``[lo, hi]``: it is drawn uniformly per
run (per campaign scene) from the run's seed (:func:`draw_faults`), so a scene is still a
pure function of its seed. (A per-palm bias is therefore a mapping, never a 2-list.)

Application (:class:`FaultInjector`, which the closed loop calls at three fixed points of
a tick):

- :meth:`FaultInjector.begin_tick` at the top of the tick: the clock of the solver-failure
  window, and the placement of obstacles that appear relative to the leading hand;
- :meth:`FaultInjector.sense`: the true palm forces (2,) N -> the sensed ones, ``NaN`` for
  a lost palm, in the order bias, noise, random dropout, loss windows;
- :meth:`FaultInjector.before_physics`: the pushes, as ``data.xfrc_applied`` (a force at
  the body's centre of mass) for the tick's physics steps, tick time in ``[start,
  start + duration)``.

A solver failure wraps the controller's backend (``controller.backend``) in a
:class:`FailingBackend` whose ``solve`` raises the real
:class:`qpdual.control.qp.SolverFailedError` for every call inside the window, so the
controller's own fallback (softened chain, then SAFE_STOP braking) runs, as it would for a
real solver failure.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Sequence

import numpy as np
import yaml

#: A number or a uniform range ``(lo, hi)`` drawn per run.
Value = float | tuple[float, float]

PALMS = ("left", "right", "both")
#: Pushable bodies: name in a fault -> MuJoCo body of the iCub model (the parcel is the scene's).
PUSH_BODIES = {"parcel": None, "left_forearm": "l_wrist_prosup_link", "right_forearm": "r_wrist_prosup_link"}
#: Stream keys of the run seed: fault ranges, then the per-tick noise and dropout.
DRAW_STREAM, TICK_STREAM = 0xFA17, 0xFA18


# ---------------------------------------------------------------------------- values
def _draw(value: Value, rng: np.random.Generator) -> float:
    if isinstance(value, tuple):
        lo, hi = value
        return lo if lo == hi else float(rng.uniform(lo, hi))
    return float(value)


def _is_drawn(value: Any) -> bool:
    return not isinstance(value, tuple)


def _json(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_json(v) for v in value]
    return value


# ---------------------------------------------------------------------------- fault types
@dataclass(frozen=True)
class Fault:
    """Base of the fault types: ``kind`` is the name in a task file."""

    kind: ClassVar[str] = ""

    def draw(self, rng: np.random.Generator) -> "Fault":
        """This fault with every range replaced by a value drawn from ``rng`` (in field order)."""
        changes: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "force":
                changes[f.name] = tuple(_draw(c, rng) for c in v)
            elif isinstance(v, tuple) and len(v) == 2 and all(isinstance(c, (int, float)) for c in v):
                changes[f.name] = _draw(v, rng)
        return dataclasses.replace(self, **changes)

    @property
    def drawn(self) -> bool:
        """True when no field is a range any more."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "force":
                if not all(_is_drawn(c) for c in v):
                    return False
            elif isinstance(v, tuple):
                return False
        return True

    def to_json(self) -> dict[str, Any]:
        """``{kind: {field: value}}``, as in a task file (ranges as lists)."""
        return {self.kind: {f.name: _json(getattr(self, f.name))
                            for f in dataclasses.fields(self)}}

    def window(self) -> tuple[float, float]:
        # the fault types have these fields, the base has none (a dataclass field there would be inherited)
        start, duration = getattr(self, "start"), getattr(self, "duration")  # noqa: B009
        return float(start), float(start) + float(duration)


@dataclass(frozen=True)
class ForceDropout(Fault):
    """Each palm's reading is lost (NaN) with ``probability`` per tick."""

    kind: ClassVar[str] = "force_dropout"
    probability: Value = 0.0


@dataclass(frozen=True)
class ForceLoss(Fault):
    """The ``palms``' readings are lost from ``start`` for ``duration`` s."""

    kind: ClassVar[str] = "force_loss"
    start: Value = 0.0
    duration: Value = 0.0
    palms: str = "both"


@dataclass(frozen=True)
class ForceNoise(Fault):
    """Zero-mean Gaussian noise of standard deviation ``std`` N on each palm's reading."""

    kind: ClassVar[str] = "force_noise"
    std: Value = 0.0


@dataclass(frozen=True)
class ForceBias(Fault):
    """A constant offset (N) added to each palm's reading."""

    kind: ClassVar[str] = "force_bias"
    left: Value = 0.0
    right: Value = 0.0

    def to_json(self) -> dict[str, Any]:
        if self.left == self.right:
            return {self.kind: {"N": _json(self.left)}}
        return {self.kind: {"N": {"left": _json(self.left), "right": _json(self.right)}}}


@dataclass(frozen=True)
class Push(Fault):
    """A force ``force`` (N, world axes) on ``body``'s centre of mass from ``start`` for
    ``duration`` s."""

    kind: ClassVar[str] = "push"
    body: str = "parcel"
    force: tuple[Value, Value, Value] = (0.0, 0.0, 0.0)
    start: Value = 0.0
    duration: Value = 0.0


@dataclass(frozen=True)
class SolverFailure(Fault):
    """Every QP solve fails (SolverFailedError) from ``start`` for ``duration`` s."""

    kind: ClassVar[str] = "solver_failure"
    start: Value = 0.0
    duration: Value = 0.0


FAULT_TYPES: dict[str, type[Fault]] = {t.kind: t for t in (ForceDropout, ForceLoss, ForceNoise, ForceBias,
                                                            Push, SolverFailure)}


# ---------------------------------------------------------------------------- parsing
class _Problem(Exception):
    def __init__(self, field: str, expected: str, got: Any) -> None:
        super().__init__(field)
        self.field, self.expected, self.got = field, expected, got


def _number(value: Any, field: str, unit: str, *, lo: float | None = None, hi: float | None = None,
            positive: bool = False) -> float:
    bounds = (("> 0" if positive else f">= {lo:g}" if lo is not None else "")
              + (f", <= {hi:g}" if hi is not None else ""))
    expected = f"a number{(' ' + bounds) if bounds else ''}{(' in ' + unit) if unit else ''} or a range [lo, hi]"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise _Problem(field, expected, value)
    x = float(value)
    if (positive and not x > 0) or (lo is not None and x < lo) or (hi is not None and x > hi):
        raise _Problem(field, expected, value)
    return x


def _value(value: Any, field: str, unit: str, **bounds: Any) -> Value:
    """A number or a range ``[lo, hi]`` with ``lo <= hi``, both within ``bounds``."""
    if isinstance(value, list):
        if len(value) != 2:
            raise _Problem(field, f"a number in {unit} or a range [lo, hi] of 2 numbers", value)
        lo = _number(value[0], f"{field}[0]", unit, **bounds)
        hi = _number(value[1], f"{field}[1]", unit, **bounds)
        if lo > hi:
            raise _Problem(field, f"a range [lo, hi] with lo <= hi in {unit}", value)
        return (lo, hi)
    return _number(value, field, unit, **bounds)


def _mapping(obj: Any, field: str, allowed: Sequence[str], required: Sequence[str] = ()) -> dict:
    if not isinstance(obj, dict):
        raise _Problem(field, f"a mapping with fields {list(allowed)}", obj)
    for key in obj:
        if key not in allowed:
            raise _Problem(f"{field}.{key}", f"one of the known fields {list(allowed)}", key)
    for key in required:
        if key not in obj:
            raise _Problem(f"{field}.{key}", "a value (missing)", None)
    return obj


def _window(obj: dict, field: str) -> dict[str, Value]:
    return {"start": _value(obj["start"], f"{field}.start", "s", lo=0.0),
            "duration": _value(obj["duration"], f"{field}.duration", "s", positive=True)}


def _parse_one(item: Any, field: str) -> Fault:
    if not isinstance(item, dict) or len(item) != 1:
        raise _Problem(field, f"a mapping of one fault kind to its parameters, one of {list(FAULT_TYPES)}", item)
    ((kind, params),) = item.items()
    if kind not in FAULT_TYPES:
        raise _Problem(field, f"a fault kind, one of {list(FAULT_TYPES)}", kind)
    f = f"{field}.{kind}"
    if params is None:
        params = {}
    if kind == "force_dropout":
        obj = _mapping(params, f, ("probability",), ("probability",))
        return ForceDropout(probability=_value(obj["probability"], f"{f}.probability", "", lo=0.0, hi=1.0))
    if kind == "force_loss":
        obj = _mapping(params, f, ("start", "duration", "palms"), ("start", "duration"))
        palms = obj.get("palms", "both")
        if palms not in PALMS:
            raise _Problem(f"{f}.palms", f"one of {list(PALMS)}", palms)
        return ForceLoss(palms=palms, **_window(obj, f))
    if kind == "force_noise":
        obj = _mapping(params, f, ("std",), ("std",))
        return ForceNoise(std=_value(obj["std"], f"{f}.std", "N", lo=0.0))
    if kind == "force_bias":
        obj = _mapping(params, f, ("N",), ("N",))
        raw = obj["N"]
        if isinstance(raw, dict):
            per = _mapping(raw, f"{f}.N", ("left", "right"), ("left", "right"))
            return ForceBias(left=_value(per["left"], f"{f}.N.left", "N"),
                             right=_value(per["right"], f"{f}.N.right", "N"))
        value = _value(raw, f"{f}.N", "N")
        return ForceBias(left=value, right=value)
    if kind == "push":
        obj = _mapping(params, f, ("body", "force", "start", "duration"), ("force", "start", "duration"))
        body = obj.get("body", "parcel")
        if body not in PUSH_BODIES:
            raise _Problem(f"{f}.body", f"one of {list(PUSH_BODIES)}", body)
        force = obj["force"]
        if not isinstance(force, list) or len(force) != 3:
            raise _Problem(f"{f}.force", "a force [x, y, z] in N (each a number or a range [lo, hi])", force)
        return Push(body=body, force=tuple(_value(c, f"{f}.force[{i}]", "N") for i, c in enumerate(force)),  # type: ignore[arg-type]
                    **_window(obj, f))
    obj = _mapping(params, f, ("start", "duration"), ("start", "duration"))
    return SolverFailure(**_window(obj, f))


def parse_faults(raw: Any, source: str, field: str = "faults") -> tuple[Fault, ...]:
    """Validate a ``faults:`` list; raises :class:`qpdual.sim.tasks.TaskError` naming
    ``source`` and the field (e.g. ``faults[1].push.force[2]``)."""
    from qpdual.sim.tasks import TaskError

    if raw is None:
        return ()
    if not isinstance(raw, list):
        raise TaskError(source, field, "a list of faults, each {KIND: {parameters}}", raw)
    out = []
    for i, item in enumerate(raw):
        try:
            out.append(_parse_one(item, f"{field}[{i}]"))
        except _Problem as p:
            raise TaskError(source, p.field, p.expected, p.got) from None
    return tuple(out)


def parse_fault_option(text: str, source: str = "--fault") -> Fault:
    """One ``--fault 'KIND: {...}'`` option (YAML, ``safe_load``)."""
    from qpdual.sim.tasks import TaskError

    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise TaskError(source, "(value)", "one YAML mapping 'KIND: {parameters}'", f"{text!r} ({problem})") from None
    try:
        return _parse_one(raw, "(value)" if not isinstance(raw, dict) else "")
    except _Problem as p:
        field = p.field.lstrip(".") or "(value)"
        raise TaskError(source, field, p.expected, p.got) from None


def draw_faults(faults: Sequence[Fault], seed: int) -> tuple[Fault, ...]:
    """The faults of the run (scene) of ``seed``: every range drawn, in list order, from
    ``default_rng([seed, DRAW_STREAM])`` (a stream of its own: the scene's sampling is
    unchanged by adding faults)."""
    rng = np.random.default_rng([int(seed), DRAW_STREAM])
    return tuple(f.draw(rng) for f in faults)


def faults_json(faults: Sequence[Fault]) -> list[dict[str, Any]]:
    return [f.to_json() for f in faults]


def from_force_fault(fault: Any) -> tuple[Fault, ...]:
    """The faults of a legacy :class:`qpdual.sim.sensing.ForceFault` (for reports)."""
    bias = np.broadcast_to(np.asarray(fault.bias, dtype=float), (2,))
    out: list[Fault] = []
    if np.any(bias != 0):
        out.append(ForceBias(left=float(bias[0]), right=float(bias[1])))
    if fault.noise_std > 0:
        out.append(ForceNoise(std=float(fault.noise_std)))
    if fault.dropout_probability > 0:
        out.append(ForceDropout(probability=float(fault.dropout_probability)))
    out.extend(ForceLoss(start=float(a), duration=float(b - a), palms="both") for a, b in fault.dropout_windows)
    return tuple(out)


# ---------------------------------------------------------------------------- injection
class FailingBackend:
    """The controller's backend, except that ``solve`` raises the real
    :class:`~qpdual.control.qp.SolverFailedError` on every call while the clock ``t``
    (set by :class:`FaultInjector` each tick) is inside one of ``windows``. Every other
    attribute is the wrapped backend's."""

    def __init__(self, inner: Any, windows: Sequence[tuple[float, float]]) -> None:
        self.inner = inner
        self.windows = tuple(windows)
        self.t = -math.inf
        self.failed_calls = 0

    def failing(self) -> bool:
        return any(a <= self.t < b for a, b in self.windows)

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        if self.failing():
            from qpdual.control.qp import SolverFailedError

            self.failed_calls += 1
            raise SolverFailedError(f"injected solver failure at t = {self.t:.3f} s (fault solver_failure)",
                                    problem=None, solver="injected")
        return self.inner.solve(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class FaultInjector:
    """Applies drawn ``faults`` to one closed-loop run (module doc for the call points).

    ``seed`` seeds the per-tick noise and dropout (``default_rng([seed, TICK_STREAM])``).
    Ranged faults are drawn first with :func:`draw_faults` from the same seed.
    """

    def __init__(self, faults: Sequence[Fault], seed: int) -> None:
        self.faults = draw_faults(faults, seed) if not all(f.drawn for f in faults) else tuple(faults)
        self._rng = np.random.default_rng([int(seed), TICK_STREAM])
        fs = self.faults
        self._bias = np.zeros(2)
        self._noise = 0.0
        self._keep = 1.0  # probability that a palm's reading survives all dropouts
        self._losses: list[tuple[float, float, np.ndarray]] = []
        for f in fs:
            if isinstance(f, ForceBias):
                self._bias += (f.left, f.right)
            elif isinstance(f, ForceNoise):
                self._noise = math.hypot(self._noise, float(f.std))  # type: ignore[arg-type]  # (drawn)
            elif isinstance(f, ForceDropout):
                self._keep *= 1.0 - float(f.probability)  # type: ignore[arg-type]  # (drawn)
            elif isinstance(f, ForceLoss):
                mask = np.array([f.palms in ("left", "both"), f.palms in ("right", "both")])
                self._losses.append((*f.window(), mask))
        self._force_faults = bool(np.any(self._bias) or self._noise > 0 or self._keep < 1.0 or self._losses)
        self.pushes = [f for f in fs if isinstance(f, Push)]
        self._push_bodies: list[int] = []
        self._solver_windows = [f.window() for f in fs if isinstance(f, SolverFailure)]
        self.backend: FailingBackend | None = None
        self._scene: Any = None
        self._loop: Any = None
        self._pushed_bodies: list[int] = []

    # -- set-up
    def attach(self, loop: Any) -> None:
        """Resolve the push bodies in ``loop.scene``; wrap ``loop.controller.backend``."""
        import mujoco

        self._loop, self._scene = loop, loop.scene
        scene = loop.scene
        for p in self.pushes:
            name = PUSH_BODIES[p.body]
            body = scene.parcel_body if name is None else mujoco.mj_name2id(scene.model, mujoco.mjtObj.mjOBJ_BODY, name)
            if body < 0:
                raise ValueError(f"fault push: the scene has no body for {p.body!r}")
            self._push_bodies.append(int(body))
        self._pushed_bodies = sorted(set(self._push_bodies))
        self._forces = np.array([p.force for p in self.pushes], dtype=float).reshape(-1, 3)
        self._windows = [p.window() for p in self.pushes]
        if self._solver_windows:
            self.backend = FailingBackend(loop.controller.backend, self._solver_windows)
            loop.controller.backend = self.backend
        self._pending = [(i, j) for i, ob in enumerate(loop.task.obstacles) for j, e in enumerate(ob.events)
                         if e.action == "appear" and e.ahead_of_hand is not None and e.position is None]
        #: where each hand-relative obstacle was placed: slot, t, position (m), gap (m)
        self.placements: list[dict[str, Any]] = []

    # -- the three call points
    def begin_tick(self, t: float) -> None:
        if self.backend is not None:
            self.backend.t = t
        if self._pending:
            self._place_pending(t)

    def _place_pending(self, t: float) -> None:
        """Resolve the ``ahead_of_hand`` appear events that are due into positions (the
        loop's task is replaced by one with those positions filled in)."""
        loop = self._loop
        obstacles = list(loop.task.obstacles)
        due = [(i, j) for i, j in self._pending if obstacles[i].events[j].t <= t + 1e-9]
        for i, j in due:
            ob = obstacles[i]
            event = ob.events[j]
            position, gap = place_ahead_of_hand(loop, i, ob, float(event.ahead_of_hand))
            events = list(ob.events)
            events[j] = dataclasses.replace(event, position=tuple(float(v) for v in position))
            obstacles[i] = dataclasses.replace(ob, events=tuple(events))
            self._pending.remove((i, j))
            self.placements.append({"slot": i, "t": float(t), "position": [float(v) for v in position],
                                    "gap_m": float(gap)})
        if due:
            loop.task = dataclasses.replace(loop.task, obstacles=tuple(obstacles))

    def sense(self, t: float, forces: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Sensed palm forces ``[left, right]`` N (NaN = lost) from ``forces`` into ``out``."""
        if out is not forces:
            out[:] = forces
        if not self._force_faults:
            return out
        out += self._bias
        if self._noise > 0:
            out += self._rng.normal(0.0, self._noise, 2)
        if self._keep < 1.0:
            out[self._rng.random(2) >= self._keep] = np.nan
        for a, b, mask in self._losses:
            if a <= t < b:
                out[mask] = np.nan
        return out

    def before_physics(self, t: float) -> None:
        """``xfrc_applied`` of the pushed bodies for this tick's physics steps."""
        if not self.pushes:
            return
        xfrc = self._scene.data.xfrc_applied
        for body in self._pushed_bodies:
            xfrc[body, :3] = 0.0
        for body, force, (a, b) in zip(self._push_bodies, self._forces, self._windows):
            if a <= t < b:
                xfrc[body, :3] += force

    def to_json(self) -> list[dict[str, Any]]:
        return faults_json(self.faults)

    def metadata(self) -> dict[str, Any]:
        """For the run's ``metadata.extra``: the drawn faults and the obstacle placements."""
        return {"faults": self.to_json(), "obstacle_placements": list(getattr(self, "placements", []))}


def place_ahead_of_hand(loop: Any, slot: int, obstacle: Any, gap: float, iterations: int = 6
                        ) -> tuple[np.ndarray, float]:
    r"""Where obstacle ``slot`` goes to appear ``gap`` m ahead of the leading hand now.

    The transport direction is :math:`d = (g - p_o)/\lVert g - p_o\rVert` (goal minus the
    object reference, root_link); the leading hand is the palm site furthest along
    :math:`d`; the obstacle's centre is put on the ray :math:`p_{lead} + s\,d` with
    :math:`s` corrected until its signed distance to the robot and the parcel (MuJoCo's
    ``mj_geomDistance``) is ``gap`` (to 0.2 mm). Returns the position and that distance."""
    scene = loop.scene
    data = scene.data
    goal = np.asarray(loop.task.goal.position, dtype=float)
    direction = goal - loop.controller.object_reference[0]
    if np.linalg.norm(direction) < 1e-6:
        direction = goal - np.asarray(loop.task.parcel.start.position, dtype=float)
    direction = direction / max(float(np.linalg.norm(direction)), 1e-12)
    T = np.eye(4)
    palms = []
    for side in ("left", "right"):
        site = scene.hand_site[side]
        scene.fill_pose_in_root(T, data.site_xpos[site], data.site_xmat[site])
        palms.append(T[:3, 3].copy())
    lead = max(palms, key=lambda p: float(p @ direction))
    size = obstacle.size[0] if obstacle.shape == "sphere" else obstacle.size
    reach = float(np.max(obstacle.size))
    s = gap + reach + 0.02
    distance = math.inf
    position = lead + s * direction
    for _ in range(iterations):
        position = lead + s * direction
        scene.set_obstacle(slot, obstacle.shape, size, position)
        distance = min(c.minimum for c in loop.clearance.compute() if c.slot == slot)
        scene.remove_obstacle(slot)
        if abs(distance - gap) < 2e-4:
            break
        s += gap - distance
    return position, distance
