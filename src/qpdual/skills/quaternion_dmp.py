r"""Quaternion DMPs for orientation (Ude et al. 2014, "Orientation in Cartesian space dynamic movement primitives").

The paper (section "Skill Dynamics") encodes an object's orientation with
quaternion DMPs so that its full 6-D pose is one skill. Quaternions are
``(w, x, y, z)``, scalar first; :math:`\omega` is the angular velocity [rad/s]
in the world frame, :math:`\dot q = \tfrac12 \omega \otimes q`.

With :math:`e(q) = 2\log(g \otimes \bar q)` the rotation vector [rad] from
:math:`q` to the goal :math:`g`, the transformation system mirrors the
position DMP (``eq:dmp_1_c`` in the Pastor 2009 form chosen in
:mod:`qpdual.skills.dmp`, same reasons):

.. math::

    \tau^2 \dot\omega = \alpha(\beta\, e(q) - \tau\omega)
                        - \alpha\beta\, e(q_0)\, k + f(k) + \tau^2 c,

with the canonical system ``eq:canonicalsystem`` and the RBF forcing term
``eq:dmp_rbf`` (3 components, [rad]). Integration keeps :math:`q` on the unit
sphere exactly: :math:`q \leftarrow \exp(\omega\,dt/2) \otimes q`, then
renormalised (norm error < 1e-12).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from qpdual.skills.demonstrations import DemonstrationError
from qpdual.skills.dmp import (
    DEFAULT_ALPHA,
    DEFAULT_ALPHA_K,
    DMP,
    TABLE_S_MAX,
    TABLE_STEPS_PER_UNIT,
    RBFForcing,
    basis_centres_widths,
    canonical_phase,
    fit_weights,
    rbf_design,
)

# ----------------------------------------------------------------------------- quaternion algebra (vectorised)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) arrays (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    q = np.array(q, dtype=float)
    q[..., 1:] *= -1.0
    return q


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vector :math:`2\\log q` [rad] (axis times angle, angle in [0, π]); (..., 3)."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0.0, -q, q)  # shortest rotation
    v = q[..., 1:]
    sin_half = np.linalg.norm(v, axis=-1, keepdims=True)
    half = np.arctan2(sin_half, q[..., :1])
    scale = np.where(sin_half > 1e-12, 2.0 * half / np.maximum(sin_half, 1e-300), 2.0)
    return v * scale


def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion :math:`\\exp(r/2)` of a rotation vector [rad]; (..., 4)."""
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    scale = np.where(angle > 1e-12, np.sin(half) / np.maximum(angle, 1e-300), 0.5)
    return np.concatenate([np.cos(half), r * scale], axis=-1)


def quat_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle [rad] of the rotation between unit quaternions ``a`` and ``b``."""
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def angular_velocity(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """World-frame angular velocity [rad/s] of a quaternion path by central differences; (T, 3)."""
    t = np.asarray(t, dtype=float)
    q = np.asarray(q, dtype=float)
    omega = np.empty((q.shape[0], 3))
    omega[1:-1] = quat_to_rotvec(quat_multiply(q[2:], quat_conjugate(q[:-2]))) / (t[2:] - t[:-2])[:, None]
    omega[0] = quat_to_rotvec(quat_multiply(q[1], quat_conjugate(q[0]))) / (t[1] - t[0])
    omega[-1] = quat_to_rotvec(quat_multiply(q[-1], quat_conjugate(q[-2]))) / (t[-1] - t[-2])
    return omega


# ----------------------------------------------------------------------------- class


@dataclass
class QuaternionDMPParameters:
    """Learned content of a quaternion DMP."""

    weights: np.ndarray  # (N, 3) [rad]
    q0: np.ndarray  # (4,)
    goal: np.ndarray  # (4,)
    tau: float
    alpha: float = DEFAULT_ALPHA
    beta: float = DEFAULT_ALPHA / 4.0
    alpha_k: float = DEFAULT_ALPHA_K
    alpha_g: float = DEFAULT_ALPHA / 2.0


class QuaternionDMP(RBFForcing):  # forcing term [rad], 3 columns
    """Orientation DMP; state ``q`` (4,), angular velocity ``omega`` (3,) [rad/s], ``omega_dot`` (3,) [rad/s²].

    Same interface as :class:`qpdual.skills.dmp.DMP`: ``fit(t, q)``,
    ``reset(q0, goal, tau=...)``, ``step(dt, coupling_acc=None) -> (q, omega, omega_dot)``
    (in place, preallocated), ``set_goal(g)``, ``rollout(dt, ...)``.
    """

    def __init__(
        self,
        n_basis: int = 50,
        *,
        alpha: float = DEFAULT_ALPHA,
        alpha_k: float = DEFAULT_ALPHA_K,
        alpha_g: float | None = None,
        regularization: float = 1e-10,
    ) -> None:
        if n_basis < 2:
            raise ValueError(f"n_basis: expected at least 2; got {n_basis}")
        self.n_basis = int(n_basis)
        self.alpha = float(alpha)
        self.beta = self.alpha / 4.0
        self.alpha_k = float(alpha_k)
        self.alpha_g = self.alpha / 2.0 if alpha_g is None else float(alpha_g)
        self.regularization = float(regularization)
        self.centres, self.widths = basis_centres_widths(self.n_basis, self.alpha_k)
        self.weights = np.zeros((self.n_basis, 3))
        self.demo_q0 = np.array([1.0, 0.0, 0.0, 0.0])
        self.demo_goal = np.array([1.0, 0.0, 0.0, 0.0])
        self.demo_tau = 1.0
        self.fitted = False
        #: What the last fit did (smoothing, noise estimate, rests); see :meth:`fit`.
        self.fit_info: dict[str, object] = {}
        self._table: list[float] | None = None
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.omega = np.zeros(3)
        self.omega_dot = np.zeros(3)
        self.t = 0.0
        self._q = [1.0, 0.0, 0.0, 0.0]
        self._w = [0.0, 0.0, 0.0]
        self._wd = [0.0, 0.0, 0.0]
        self._g = [1.0, 0.0, 0.0, 0.0]
        self._g_target = [1.0, 0.0, 0.0, 0.0]
        self._e0 = [0.0, 0.0, 0.0]
        self._tau = 1.0
        self._s = 0.0

    def fit(self, t: np.ndarray, q: np.ndarray, *, source: str = "argument q",
            smoothing: str = "auto") -> QuaternionDMP:
        r"""Fit to a demonstrated orientation path ``q`` (T, 4) at times ``t`` [s] by least squares.

        ``smoothing="auto"`` (default): the path is written as rotation vectors from the start,
        :math:`r_i = 2\log(q_i \otimes \bar q_0)` (continuous for rotations below π), smoothed by the
        minimum-jerk smoothing spline of :func:`qpdual.skills.preprocessing.smooth_derivatives`
        (same equation and penalty choice as the position DMP, rests kept), and mapped back,
        :math:`q_i = \exp(\hat r_i / 2) \otimes q_0`; :math:`\omega` and :math:`\dot\omega` are then
        differences of the smooth path, exactly 0 at a resting end. ``"none"``: differences of
        the raw quaternions (exact on noise-free data, amplifies noise). :attr:`fit_info` says
        what was done.
        """
        return self.fit_many([(t, q)], sources=[source], smoothing=smoothing)

    def fit_many(self, demonstrations, *, sources=None, smoothing: str = "auto") -> QuaternionDMP:
        """Fit one orientation DMP to several demonstrations ``[(t, q), ...]`` (time-normalised, each
        with its own start, goal and duration, rows weighted by ``1 / T_d``; see
        :meth:`qpdual.skills.dmp.DMP.fit_many`). Start, goal: the demonstrations' normalised mean
        quaternions; duration: their mean."""
        if len(demonstrations) == 0:
            raise DemonstrationError("demonstrations", "orientation", "at least one demonstration", "none")
        if smoothing not in ("auto", "none"):
            raise ValueError(f"smoothing: expected 'auto' or 'none'; got {smoothing!r}")
        sources = list(sources) if sources is not None else [f"demonstration {i}" for i in range(len(demonstrations))]
        parts = [self._forcing_rows(t, q, source, smoothing) for (t, q), source in zip(demonstrations, sources)]
        single = len(parts) == 1
        weight = [np.ones(p[0].shape[0]) if single
                  else np.full(p[0].shape[0], 1.0 / math.sqrt(p[0].shape[0])) for p in parts]
        design = np.vstack([p[0] * w[:, None] for p, w in zip(parts, weight)])
        targets = np.vstack([p[1] * w[:, None] for p, w in zip(parts, weight)])
        # starting at rest: f(0) = 0 exactly, no angular-acceleration step at t = 0
        constraint = (rbf_design(np.array([1.0]), self.centres, self.widths)[0]
                      if all(p[5].get("rest_start") for p in parts) else None)
        self.weights = fit_weights(design, targets, self.regularization, constraint=constraint)
        self.demo_q0, self.demo_goal = _mean_quaternion([p[2] for p in parts]), _mean_quaternion([p[3] for p in parts])
        self.demo_tau = float(np.mean([p[4] for p in parts]))
        self.fit_info = parts[0][5] if single else {"demonstrations": [p[5] for p in parts]}
        self.fitted = True
        self._table = None
        self.reset()
        return self

    def _forcing_rows(self, t, q, source: str, smoothing: str):
        """Design rows, forcing targets, start, goal, duration and fit info of one demonstration."""
        t = np.asarray(t, dtype=float).reshape(-1)
        q = np.asarray(q, dtype=float)
        if t.size == 0:
            raise DemonstrationError(source, "t", "a non-empty demonstration", "0 samples")
        if q.shape != (t.size, 4):
            raise DemonstrationError(source, "orientation", f"shape ({t.size}, 4)", f"shape {q.shape}")
        if t.size < 2 * self.n_basis:
            raise DemonstrationError(source, "t",
                                     f"at least {2 * self.n_basis} samples for {self.n_basis} "
                                     "basis functions", f"{t.size}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q))):
            raise DemonstrationError(source, "orientation", "finite values", "NaN or inf")
        if np.any(np.diff(t) <= 0):
            raise DemonstrationError(source, "t", "strictly increasing timestamps")
        norms = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            raise DemonstrationError(source, "orientation", "unit quaternions")
        q = q / norms[:, None]
        q = q.copy()
        for i in range(1, q.shape[0]):
            if np.dot(q[i], q[i - 1]) < 0:
                q[i] = -q[i]
        if float(np.max(quat_angle(q, q[0]))) < 1e-6:
            raise DemonstrationError(source, "orientation", "some rotation (> 1 µrad)", "a constant orientation")
        info: dict[str, object] = {"smoothing": smoothing, "rest_start": False}
        if smoothing == "auto":
            from qpdual.skills.preprocessing import smooth_derivatives

            rotvec = quat_to_rotvec(quat_multiply(q, quat_conjugate(q[0])))
            sm = smooth_derivatives(t, rotvec)
            q = quat_multiply(rotvec_to_quat(sm.position), q[0])
            info.update(noise_std_rad=sm.noise_std.tolist(), smoothing_lambda_s6=sm.lam,
                        rest_start=sm.rest_start, rest_end=sm.rest_end)
        omega = angular_velocity(t, q)
        omega_dot = np.gradient(omega, t, axis=0, edge_order=2)
        if smoothing == "auto":
            for at_rest, i in ((sm.rest_start, 0), (sm.rest_end, -1)):
                if at_rest:
                    omega[i] = 0.0
                    omega_dot[i] = 0.0
        tau = float(t[-1] - t[0])
        s = (t - t[0]) / tau
        k = canonical_phase(s, self.alpha_k)[:, None]
        goal = q[-1]
        e = quat_to_rotvec(quat_multiply(goal, quat_conjugate(q)))
        e0 = e[0]
        targets = tau**2 * omega_dot - self.alpha * (self.beta * e - tau * omega) + self.alpha * self.beta * e0 * k
        design = rbf_design(k[:, 0], self.centres, self.widths)
        return design, targets, q[0].copy(), goal.copy(), tau, info

    @property
    def parameters(self) -> QuaternionDMPParameters:
        return QuaternionDMPParameters(
            self.weights.copy(), self.demo_q0.copy(), self.demo_goal.copy(), self.demo_tau,
            self.alpha, self.beta, self.alpha_k, self.alpha_g,
        )

    @classmethod
    def from_parameters(cls, p: QuaternionDMPParameters) -> QuaternionDMP:
        w = np.asarray(p.weights, dtype=float)
        dmp = cls(w.shape[0], alpha=p.alpha, alpha_k=p.alpha_k, alpha_g=p.alpha_g)
        dmp.weights = w.copy()
        dmp.demo_q0 = np.asarray(p.q0, dtype=float).copy()
        dmp.demo_goal = np.asarray(p.goal, dtype=float).copy()
        dmp.demo_tau = float(p.tau)
        dmp.fitted = True
        dmp.reset()
        return dmp

    def reset(
        self,
        q0: Sequence[float] | np.ndarray | None = None,
        goal: Sequence[float] | np.ndarray | None = None,
        *,
        tau: float | None = None,
        omega0: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        """Start from ``q0`` (angular velocity ``omega0`` [rad/s], default 0) towards ``goal``, duration ``tau`` [s]."""
        q0 = self.demo_q0 if q0 is None else _unit(q0, "q0")
        goal = self.demo_goal if goal is None else _unit(goal, "goal")
        omega0 = np.zeros(3) if omega0 is None else np.asarray(omega0, dtype=float).reshape(3)
        tau = self.demo_tau if tau is None else float(tau)
        if not (tau > 0 and math.isfinite(tau)):
            raise ValueError(f"tau: expected a positive duration in seconds; got {tau}")
        self._tau = tau
        self._s = 0.0
        self.t = 0.0
        self._q[:] = q0.tolist()
        self._w[:] = omega0.tolist()
        self._wd[:] = [0.0, 0.0, 0.0]
        self._g[:] = goal.tolist()
        self._g_target[:] = goal.tolist()
        self._e0[:] = quat_to_rotvec(quat_multiply(goal, quat_conjugate(q0))).tolist()
        self.q[:] = q0
        self.omega[:] = omega0
        self.omega_dot[:] = 0.0

    def set_goal(self, goal: Sequence[float] | np.ndarray, *, immediate: bool = False) -> None:
        """Change the goal orientation mid-run (filtered, continuous; see :meth:`DMP.set_goal`)."""
        g = _unit(goal, "goal")
        if np.dot(g, self._g) < 0:
            g = -g
        self._g_target[:] = g.tolist()
        if immediate:
            self._g[:] = g.tolist()

    @property
    def goal(self) -> np.ndarray:
        return np.array(self._g_target)

    def step(
        self, dt: float, coupling_acc: Sequence[float] | np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance one tick of ``dt`` [s]; ``coupling_acc`` [rad/s²] is added. Returns ``(q, omega, omega_dot)``.

        A tick too long for the gains is split into equal sub-steps
        (:func:`qpdual.skills.dmp.stable_substeps`)."""
        return self._substepped(dt, coupling_acc)

    def _step(
        self, dt: float, coupling_acc: Sequence[float] | np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._table is None and self.fitted:
            self._forcing_table()
        table = self._table
        q, w, wd, g = self._q, self._w, self._wd, self._g
        tau, alpha, beta = self._tau, self.alpha, self.beta
        s = self._s
        k = math.exp(-self.alpha_k * s)
        ex, ey, ez = _rotvec_between(g, q)
        e = (ex, ey, ez)
        pos = s * TABLE_STEPS_PER_UNIT
        i = int(pos)
        use_table = table is not None and i < TABLE_S_MAX * TABLE_STEPS_PER_UNIT
        frac = pos - i
        inv_tau2 = 1.0 / (tau * tau)
        ab = alpha * beta
        e0 = self._e0
        for j in range(3):
            f = 0.0
            if use_table and table is not None:  # (use_table implies it; narrows the type)
                a = table[i * 3 + j]
                f = a + (table[i * 3 + 3 + j] - a) * frac
            acc = (alpha * (beta * e[j] - tau * w[j]) - ab * e0[j] * k + f) * inv_tau2
            if coupling_acc is not None:
                acc += coupling_acc[j]
            wd[j] = acc
            w[j] += acc * dt
        # q <- exp(omega dt / 2) ⊗ q
        _integrate(q, w[0] * dt, w[1] * dt, w[2] * dt)
        # goal filter: g <- exp(c · log(g_target ⊗ ḡ)) ⊗ g
        gain = 1.0 - math.exp(-self.alpha_g * dt / tau)
        rx, ry, rz = _rotvec_between(self._g_target, g)
        if rx or ry or rz:
            _integrate(g, rx * gain, ry * gain, rz * gain)
        self._s = s + dt / tau
        self.t += dt
        self.q[:] = q
        self.omega[:] = w
        self.omega_dot[:] = wd
        return self.q, self.omega, self.omega_dot

    def rollout(
        self,
        dt: float,
        duration: float | None = None,
        *,
        q0: Sequence[float] | np.ndarray | None = None,
        goal: Sequence[float] | np.ndarray | None = None,
        tau: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reset and integrate; returns ``(t, q, omega)`` with shapes (S+1,), (S+1, 4), (S+1, 3)."""
        self.reset(q0, goal, tau=tau)
        duration = self._tau if duration is None else float(duration)
        steps = int(round(duration / dt))
        out_q = np.empty((steps + 1, 4))
        out_w = np.empty((steps + 1, 3))
        out_q[0], out_w[0] = self.q, self.omega
        for i in range(steps):
            self.step(dt)
            out_q[i + 1] = self._q
            out_w[i + 1] = self._w
        return np.arange(steps + 1) * dt, out_q, out_w


def _mean_quaternion(qs: list[np.ndarray]) -> np.ndarray:
    """Normalised mean of unit quaternions, signs aligned with the first (exact for one)."""
    ref = qs[0]
    total = np.sum([q if np.dot(q, ref) >= 0 else -q for q in qs], axis=0)
    return total / np.linalg.norm(total)


def _unit(q: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: expected a quaternion (w, x, y, z); got {q!r}")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-3:
        raise ValueError(f"{name}: expected a unit quaternion; got norm {n:.6g}")
    return q / n


def _rotvec_between(a: list[float], b: list[float]) -> tuple[float, float, float]:
    """Rotation vector of ``a ⊗ b̄`` in float math (shortest)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    # a ⊗ conj(b)
    w = aw * bw + ax * bx + ay * by + az * bz
    x = -aw * bx + ax * bw - ay * bz + az * by
    y = -aw * by + ax * bz + ay * bw - az * bx
    z = -aw * bz - ax * by + ay * bx + az * bw
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    sin_half = math.sqrt(x * x + y * y + z * z)
    if sin_half < 1e-12:
        return 2.0 * x, 2.0 * y, 2.0 * z
    scale = 2.0 * math.atan2(sin_half, w) / sin_half
    return x * scale, y * scale, z * scale


def _integrate(q: list[float], rx: float, ry: float, rz: float) -> None:
    """In place: ``q <- exp(r/2) ⊗ q``, renormalised."""
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        c, sc = 1.0, 0.5
    else:
        c = math.cos(0.5 * angle)
        sc = math.sin(0.5 * angle) / angle
    pw, px, py, pz = c, rx * sc, ry * sc, rz * sc
    qw, qx, qy, qz = q
    w = pw * qw - px * qx - py * qy - pz * qz
    x = pw * qx + px * qw + py * qz - pz * qy
    y = pw * qy - px * qz + py * qw + pz * qx
    z = pw * qz + px * qy - py * qx + pz * qw
    n = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
    q[0], q[1], q[2], q[3] = w * n, x * n, y * n, z * n


def learn_quaternion_dmp(demo, n_basis: int = 50, **kwargs) -> QuaternionDMP:
    """Fit a quaternion DMP to a demonstration's ``orientation`` (errors name its file), or to a list
    of demonstrations (:meth:`QuaternionDMP.fit_many`)."""
    demos = list(demo) if isinstance(demo, (list, tuple)) else [demo]
    for d in demos:
        if d.orientation is None:
            raise DemonstrationError(d.source, "orientation", "columns qw, qx, qy, qz for a quaternion DMP", "none")
    return QuaternionDMP(n_basis, **kwargs).fit_many([(d.t, d.orientation) for d in demos],
                                                     sources=[d.source for d in demos])


class PoseDMP:
    """A full 6-D pose skill: a 3-D position :class:`~qpdual.skills.dmp.DMP` and a :class:`QuaternionDMP`
    sharing the canonical time (same ``tau``)."""

    def __init__(self, position: DMP, orientation: QuaternionDMP) -> None:
        if position.n_dims != 3:
            raise ValueError(f"position: expected a 3-D DMP; got {position.n_dims}-D")
        self.position = position
        self.orientation = orientation

    def reset(self, y0=None, q0=None, goal=None, goal_q=None, *, tau: float | None = None) -> None:
        """Start both parts; ``tau`` [s] defaults to the position DMP's demonstrated duration."""
        tau = self.position.demo_tau if tau is None else tau
        self.position.reset(y0, goal, tau=tau)
        self.orientation.reset(q0, goal_q, tau=tau)

    def step(self, dt: float, coupling_acc=None, coupling=None):
        """One tick: returns ``((y, yd, ydd), (q, omega, omega_dot))``."""
        return self.position.step(dt, coupling_acc, coupling), self.orientation.step(dt)


def learn_pose_dmp(demo, n_basis: int = 50) -> PoseDMP:
    """Fit a :class:`PoseDMP` to a 3-D demonstration with orientation, or to a list of them."""
    from qpdual.skills.dmp import learn_dmp

    for d in (demo if isinstance(demo, (list, tuple)) else [demo]):
        if d.dim != 3:
            raise DemonstrationError(d.source, "position", "3-D positions (x, y, z) for a pose DMP", f"{d.dim}-D")
    return PoseDMP(learn_dmp(demo, n_basis), learn_quaternion_dmp(demo, n_basis))
