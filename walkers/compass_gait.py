"""Compass gait walker on a slope (math.md Sec. 8, paper Sec. III-A).

Two rod legs of length ``l`` joined at a hip, point masses ``m`` on the legs (``b`` from the
hip, ``a`` from the foot) and ``m_h`` at the hip, a hip torque ``u`` and frictionless point
feet. Between heel strikes the stance foot is a pin joint and the walker is a double
pendulum; at a heel strike the collision is instantaneous and perfectly inelastic and the
legs swap roles.

Conventions (all angles in radians):

* Internal (stance/swing) state ``y = [th_st, th_sw, dth_st, dth_sw]``: angles of the legs
  from the *true* vertical, clockwise positive, i.e. positive when the hip is ahead of that
  leg's foot. The walker walks towards ``+x``.
* Paper (left/right) state ``x = [q_l, q_r, dq_l, dq_r]``: the same angles labelled by leg.
  Which leg is in stance is kept by the environment and reported in ``info["stance"]``.
* Slope angle ``gamma``: positive downhill (the passive walker of Goswami et al. walks
  down ``gamma = 0.0525``); the paper's 1 degree *uphill* slope is ``gamma = -pi/180``.
* World frame: ``x`` horizontal forward, ``y`` vertical up, origin at the stance foot at
  reset. The slope is the line ``y = -x tan(gamma)``; the slope frame has ``s`` along the slope
  (forward, i.e. uphill for ``gamma < 0``) and ``n`` along its upward normal.
* Hip torque ``u`` (stance/swing functions): generalised force ``B u`` with ``B = [-1, 1]^T``,
  i.e. ``+u`` on the swing leg and ``-u`` on the stance leg.

The functions below are pure numpy/scipy and can be used without the environment.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from scipy.integrate import solve_ivp

__all__ = [
    "CompassGaitEnv",
    "CompassGaitParams",
    "FixedPoint",
    "FlowResult",
    "Impact",
    "angular_momentum",
    "at_rest",
    "collect_rollout",
    "double_support_forces",
    "find_passive_fixed_point",
    "heel_strike_guard",
    "hip_kinematics",
    "impact_map",
    "kinetic_energy",
    "left_right_to_stance_swing",
    "mass_matrix",
    "mechanical_energy",
    "point_mass_kinematics",
    "poincare_map",
    "potential_energy",
    "simulate",
    "stance_swing_to_left_right",
    "swing_dynamics",
    "swing_foot_clearance",
    "swing_foot_lift_rate",
    "swing_foot_position",
    "toe_off_impact_map",
    "walker_geometry",
]

#: Default initial state mean of the paper, ``[q_l, q_r, dq_l, dq_r]`` with the left leg in stance.
PAPER_INITIAL_MEAN = (-0.36, 0.23, 0.0, -0.8)
#: Default initial state covariance of the paper (``1e-4 I``).
PAPER_INITIAL_VARIANCE = 1e-4
#: The passive period-one gait on ``gamma = 0.0525`` quoted in math.md Sec. 8 (4 digits).
PASSIVE_GAMMA = 0.0525
PASSIVE_FIXED_POINT = (-0.2188, 0.3238, 1.0929, 0.3762)


@dataclass(frozen=True)
class CompassGaitParams:
    """Physical parameters of the compass gait walker and its fall thresholds.

    Attributes:
        gamma: slope angle (rad), positive downhill; the default is 1 degree uphill.
        l: leg length (m).
        a: distance of the leg mass from the foot (m).
        b: distance of the leg mass from the hip (m); ``a + b == l``.
        m: mass of each leg (kg).
        m_h: hip mass (kg).
        g: gravitational acceleration (m/s^2).
        max_torque: hip torque limit (N m); actions are clipped to ``[-max_torque, max_torque]``.
        alpha_min: inter-leg angle (rad) the swing foot must be ahead of the stance foot before
            a ground contact counts as a heel strike; contacts at mid-stance
            (``|th_sw - th_st| < alpha_min``) are ignored (the foot is assumed to clear the
            ground, "foot scuffing" is not modelled).
        min_hip_height: the walker has fallen when the hip is lower than this above the slope
            (m, measured along the slope normal).
        max_leg_angle: the walker has fallen when a leg is further than this from the true
            vertical (rad).
        toe_off_impulse: an impulse (N s) that the trailing leg pushes off the ground with,
            along its own axis, at every heel strike, at the instant of the collision (the
            actuated compass gait of Byl and Tedrake, ICRA 2008, the reference the paper
            gives for the walker's dynamics and contact model). 0, the default, is the
            plain hip-actuated walker.
        double_support: if True, the walker can come to rest on both feet. At a heel
            strike whose trailing foot :func:`impact_map` would move into the slope, that
            foot takes an impulse too and the walker stops on both feet (without it the
            foot passes through the slope). A swing foot that comes down *behind* the
            stance foot while the hip rolls back strikes the slope (a plastic collision,
            no push-off; the walker rolls on back over it, or stops on both feet when the
            front foot would lift slower than ``rest_speed``). A swing foot behind the
            stance foot while the hip moves forward is a scuff, ignored as without it. A
            rest lasts: with friction holding the feet, the hip torque cannot lift either
            foot (the feet's normal forces do not depend on it,
            :func:`double_support_forces`). False, the default, is the paper's model.
        rest_speed: with ``double_support``, the slowest lift-off (m/s, along the slope
            normal) of the front foot after a rear-foot strike; a slower one is a rest
            (it ends the rocking between the feet that follows).
    """

    gamma: float = -math.pi / 180.0
    l: float = 1.0
    a: float = 0.5
    b: float = 0.5
    m: float = 5.0
    m_h: float = 10.0
    g: float = 9.81
    max_torque: float = 20.0
    alpha_min: float = 0.02
    min_hip_height: float = 0.7
    max_leg_angle: float = math.pi / 2.0
    toe_off_impulse: float = 0.0
    double_support: bool = False
    rest_speed: float = 0.05

    def __post_init__(self) -> None:
        numbers = ("gamma", "l", "a", "b", "m", "m_h", "g", "max_torque", "alpha_min")
        for name in (*numbers, "toe_off_impulse", "rest_speed"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"CompassGaitParams.{name} must be a finite number, got {value!r}")
        if not isinstance(self.double_support, bool):
            raise ValueError(
                f"CompassGaitParams.double_support must be a bool, got {self.double_support!r}"
            )
        if self.rest_speed < 0:
            raise ValueError(
                f"CompassGaitParams.rest_speed must be non-negative, got {self.rest_speed}"
            )
        if self.toe_off_impulse < 0:
            raise ValueError(
                f"CompassGaitParams.toe_off_impulse must be non-negative, got {self.toe_off_impulse}"
            )
        for name in ("l", "a", "b", "m", "m_h", "g", "max_torque"):
            if getattr(self, name) <= 0:
                raise ValueError(
                    f"CompassGaitParams.{name} must be positive, got {getattr(self, name)}"
                )
        if abs(self.a + self.b - self.l) > 1e-9 * self.l:
            raise ValueError(
                f"CompassGaitParams needs a + b == l, got a={self.a}, b={self.b}, l={self.l}"
            )
        if not 0.0 <= self.alpha_min < 0.5:
            raise ValueError(
                f"CompassGaitParams.alpha_min must be in [0, 0.5), got {self.alpha_min}"
            )
        if not abs(self.gamma) < 0.5:
            raise ValueError(
                f"CompassGaitParams.gamma must satisfy |gamma| < 0.5 rad, got {self.gamma}"
            )
        if not 0.0 <= self.min_hip_height < self.l:
            raise ValueError(
                f"CompassGaitParams.min_hip_height must be in [0, l), got {self.min_hip_height}"
            )
        if not 0.0 < self.max_leg_angle <= math.pi:
            raise ValueError(
                f"CompassGaitParams.max_leg_angle must be in (0, pi], got {self.max_leg_angle}"
            )


# ----------------------------------------------------------------------------------------------
# Pure dynamics (stance/swing coordinates)
# ----------------------------------------------------------------------------------------------


def _as_state(state: Any, name: str = "state") -> np.ndarray:
    y = np.asarray(state, dtype=np.float64)
    if y.ndim == 0 or y.shape[-1] != 4:
        raise ValueError(f"{name} must have a last dimension of size 4, got shape {y.shape}")
    return y


def mass_matrix(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Mass matrix ``M(q)`` of the swing phase (math.md Sec. 8).

    Args:
        state: `... x 4` (or `... x 2` angles) stance/swing state.
        params: walker parameters.

    Returns:
        `... x 2 x 2` symmetric positive definite matrix.
    """
    q = np.asarray(state, dtype=np.float64)
    if q.ndim == 0 or q.shape[-1] not in (2, 4):
        raise ValueError(f"state must have a last dimension of size 2 or 4, got shape {q.shape}")
    p = params
    m11 = np.full(q.shape[:-1], (p.m_h + p.m) * p.l**2 + p.m * p.a**2)
    m12 = -p.m * p.l * p.b * np.cos(q[..., 1] - q[..., 0])
    m22 = np.full(q.shape[:-1], p.m * p.b**2)
    return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)


def swing_dynamics(state: Any, u: Any, params: CompassGaitParams) -> np.ndarray:
    """Time derivative of the swing phase, ``M(q) qdd = B u - bias(q, dq)`` (math.md Sec. 8).

    Args:
        state: `... x 4` stance/swing state ``[th_st, th_sw, dth_st, dth_sw]``.
        u: `...` (or scalar) hip torque; ``+u`` acts on the swing leg, ``-u`` on the stance leg.
        params: walker parameters.

    Returns:
        `... x 4` derivative ``[dth_st, dth_sw, ddth_st, ddth_sw]``.
    """
    y = _as_state(state)
    u = np.asarray(u, dtype=np.float64)
    p = params
    th_st, th_sw, d_st, d_sw = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    # 1. Mass matrix M(q) (symmetric, positive definite).
    m11 = (p.m_h + p.m) * p.l**2 + p.m * p.a**2
    m12 = -p.m * p.l * p.b * np.cos(th_sw - th_st)
    m22 = p.m * p.b**2
    # 2. Coriolis/centripetal plus gravity terms.
    s = np.sin(th_st - th_sw)
    bias1 = -p.m * p.l * p.b * d_sw**2 * s - (p.m_h * p.l + p.m * (p.a + p.l)) * p.g * np.sin(th_st)
    bias2 = p.m * p.l * p.b * d_st**2 * s + p.m * p.b * p.g * np.sin(th_sw)
    # 3. Solve the 2 x 2 system by Cramer's rule.
    r1 = -u - bias1
    r2 = u - bias2
    det = m11 * m22 - m12**2
    dd_st = (m22 * r1 - m12 * r2) / det
    dd_sw = (m11 * r2 - m12 * r1) / det
    return np.stack(np.broadcast_arrays(d_st, d_sw, dd_st, dd_sw), axis=-1)


def _make_rhs(params: CompassGaitParams) -> Callable[[float, np.ndarray, float], list[float]]:
    """Scalar (``math``-module) version of :func:`swing_dynamics` for ``solve_ivp`` (fast)."""
    p = params
    m11 = (p.m_h + p.m) * p.l**2 + p.m * p.a**2
    mlb = p.m * p.l * p.b
    m22 = p.m * p.b**2
    g1 = (p.m_h * p.l + p.m * (p.a + p.l)) * p.g
    g2 = p.m * p.b * p.g
    cos, sin = math.cos, math.sin

    def rhs(t: float, y: np.ndarray, u: float) -> list[float]:
        th_st, th_sw, d_st, d_sw = y
        m12 = -mlb * cos(th_sw - th_st)
        s = sin(th_st - th_sw)
        r1 = -u + mlb * d_sw * d_sw * s + g1 * sin(th_st)
        r2 = u - mlb * d_st * d_st * s - g2 * sin(th_sw)
        det = m11 * m22 - m12 * m12
        return [d_st, d_sw, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det]

    return rhs


def heel_strike_guard(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Heel-strike guard ``2 gamma - th_st - th_sw`` (zero when both feet are on the slope).

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `...` guard value; with the swing foot ahead (``th_sw < th_st``) it is positive while
        the swing foot is above the slope.
    """
    y = _as_state(state)
    return 2.0 * params.gamma - y[..., 0] - y[..., 1]


def swing_foot_clearance(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Height of the swing foot above the slope, along the slope normal.

    ``l [cos(th_st - gamma) - cos(th_sw - gamma)] = 2 l sin(guard / 2) sin((th_st - th_sw) / 2)``.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `...` clearance (m); negative when the foot is below the slope.
    """
    y = _as_state(state)
    return params.l * (np.cos(y[..., 0] - params.gamma) - np.cos(y[..., 1] - params.gamma))


def _guard_events(params: CompassGaitParams) -> tuple[Callable[..., float], Callable[..., float]]:
    """Terminal ``solve_ivp`` events on the guard ``2 gamma - th_st - th_sw``.

    Returns:
        ``(down, up)``: ``down`` fires when the guard crosses zero from above (a heel strike if
        the swing foot is then at least ``alpha_min`` ahead, otherwise an ignored contact near
        mid-stance or behind the stance foot); ``up`` fires when it crosses from below and
        re-arms ``down`` after an ignored contact.
    """
    two_gamma = 2.0 * params.gamma

    def down(t: float, y: np.ndarray, u: float) -> float:
        return two_gamma - y[0] - y[1]

    def up(t: float, y: np.ndarray, u: float) -> float:
        return two_gamma - y[0] - y[1]

    down.terminal, down.direction = True, -1.0  # type: ignore[attr-defined]
    up.terminal, up.direction = True, 1.0  # type: ignore[attr-defined]
    return down, up


_GUARD_ZERO = 1e-12
_REST_GUARD = 1e-9


def _is_strike(y: np.ndarray, params: CompassGaitParams) -> bool:
    """Guard crossing downwards with the swing foot at least ``alpha_min`` ahead."""
    return bool(y[1] - y[0] < -params.alpha_min)


def _armed(y: np.ndarray, params: CompassGaitParams) -> bool:
    """Whether the next guard crossing can be a downward one (the guard is positive, or zero
    and increasing)."""
    g = 2.0 * params.gamma - y[0] - y[1]
    return bool(g > _GUARD_ZERO or (abs(g) <= _GUARD_ZERO and -(y[2] + y[3]) > 0.0))


def impact_map(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Heel-strike map: perfectly inelastic collision and swap of the leg roles.

    Angular momentum of the whole walker about the new contact point and of the trailing leg
    about the hip are conserved, ``Q+ [dth_sw+, dth_st+] = Q- [dth_sw-, dth_st-]`` with the
    ``Q`` matrices of math.md Sec. 8; the angles swap, ``th_st+ = th_sw-, th_sw+ = th_st-``.
    With ``params.toe_off_impulse > 0`` the trailing leg's push-off acts in the same instant
    (:func:`toe_off_impact_map`).

    Args:
        state: `... x 4` pre-impact stance/swing state.
        params: walker parameters.

    Returns:
        `... x 4` post-impact stance/swing state (in the new roles).
    """
    if params.toe_off_impulse > 0:
        return toe_off_impact_map(state, params)
    return _plastic_impact(state, params)


def _plastic_impact(state: Any, params: CompassGaitParams) -> np.ndarray:
    """:func:`impact_map` without a push-off (also a rear foot's strike in double support)."""
    y = _as_state(state)
    p = params
    th_st, th_sw, d_st, d_sw = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    # 1. Inter-leg angle and the two momentum matrices (velocities ordered [swing, stance]).
    c = np.cos(th_sw - th_st)
    mab = p.m * p.a * p.b
    qm11, qm12 = -mab, -mab + (p.m_h * p.l**2 + 2.0 * p.m * p.a * p.l) * c
    qm21, qm22 = 0.0, -mab
    qp11 = p.m * p.b * (p.b - p.l * c)
    qp12 = p.m * p.l * (p.l - p.b * c) + p.m * p.a**2 + p.m_h * p.l**2
    qp21 = p.m * p.b**2
    qp22 = -p.m * p.b * p.l * c
    # 2. Right-hand side Q- [dth_sw-, dth_st-].
    h1 = qm11 * d_sw + qm12 * d_st
    h2 = qm21 * d_sw + qm22 * d_st
    # 3. Solve Q+ [dth_sw+, dth_st+] = h; the first entry belongs to the new swing leg.
    det = qp11 * qp22 - qp12 * qp21
    d_sw_new = (qp22 * h1 - qp12 * h2) / det
    d_st_new = (qp11 * h2 - qp21 * h1) / det
    return np.stack(np.broadcast_arrays(th_sw, th_st, d_st_new, d_sw_new), axis=-1)


def toe_off_impact_map(
    state: Any, params: CompassGaitParams, impulse: float | None = None
) -> np.ndarray:
    """Heel strike with a push-off: the collision of the leading foot and an axial impulse
    of the trailing leg on the ground, in the same instant (Byl and Tedrake, ICRA 2008).

    In floating-base coordinates ``q = [x_f, y_f, th_st, th_sw]`` (``x_f, y_f`` the
    trailing, i.e. stance, foot) with the point masses' mass matrix ``M(q)``, the impulses
    change the velocities by ``M (dq+ - dq-) = J_t^T e_t P + J_l^T Lambda``: ``P`` along
    the trailing leg (foot to hip, ``e_t = [sin th_st, cos th_st]``) at the trailing foot
    (``J_t = [I, 0, 0]``), and the ground's impulse ``Lambda`` (2-D) on the leading foot,
    perfectly inelastic, ``J_l dq+ = 0``. With ``P = 0`` this is :func:`impact_map`'s
    collision (the trailing foot leaves the ground either way).

    Args:
        state: `... x 4` pre-impact stance/swing state.
        params: walker parameters.
        impulse: ``P`` (N s); default ``params.toe_off_impulse``.

    Returns:
        `... x 4` post-impact stance/swing state (in the new roles).
    """
    y = _as_state(state)
    p = params
    P = p.toe_off_impulse if impulse is None else float(impulse)
    th_st, th_sw, d_st, d_sw = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    batch = y.shape[:-1]

    # 1. Jacobians (`... x 2 x 4`) of the three point masses and of the leading foot
    def col(v: np.ndarray) -> np.ndarray:
        return np.stack([np.cos(v), -np.sin(v)], axis=-1)  # d[sin v, cos v]/dv

    eye = np.broadcast_to(np.eye(2), (*batch, 2, 2))
    zero = np.zeros((*batch, 2))

    def jac(k_st: float, k_sw: float) -> np.ndarray:
        return np.concatenate(
            [eye, (k_st * col(th_st))[..., None], (k_sw * col(th_sw))[..., None]], axis=-1
        )

    J_leg_st = jac(p.a, 0.0)  # f + a e_st
    J_hip = jac(p.l, 0.0)  # f + l e_st
    J_leg_sw = jac(p.l, -p.b)  # hip - b e_sw
    J_lead = jac(p.l, -p.l)  # hip - l e_sw
    # 2. M = sum_k m_k J_k^T J_k  (`... x 4 x 4`)
    M = sum(
        m * np.swapaxes(J, -1, -2) @ J
        for m, J in ((p.m, J_leg_st), (p.m_h, J_hip), (p.m, J_leg_sw))
    )
    # 3. [M, -J_l^T; J_l, 0] [dq+; Lambda] = [M dq- + J_t^T e_t P; 0]
    dq = np.stack(np.broadcast_arrays(zero[..., 0], zero[..., 1], d_st, d_sw), axis=-1)
    rhs_top = (M @ dq[..., None])[..., 0]
    rhs_top = rhs_top + np.concatenate(
        [P * np.stack([np.sin(th_st), np.cos(th_st)], axis=-1), zero], axis=-1
    )
    A = np.zeros((*batch, 6, 6))
    A[..., :4, :4] = M
    A[..., :4, 4:] = -np.swapaxes(J_lead, -1, -2)
    A[..., 4:, :4] = J_lead
    b = np.concatenate([rhs_top, np.zeros((*batch, 2))], axis=-1)
    sol = np.linalg.solve(A, b[..., None])[..., 0]
    # 4. The leading leg is the new stance leg; angular velocities are those of the legs.
    return np.stack(np.broadcast_arrays(th_sw, th_st, sol[..., 3], sol[..., 2]), axis=-1)


def swing_foot_lift_rate(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Rate of :func:`swing_foot_clearance`: the swing foot's speed off the slope (m/s).

    ``-l sin(th_st - gamma) dth_st + l sin(th_sw - gamma) dth_sw``; right after a heel
    strike it is the trailing foot's lift-off speed (negative: it would go into the ground).

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `...` speed along the slope's upward normal (m/s).
    """
    y = _as_state(state)
    g, l = params.gamma, params.l
    return -l * np.sin(y[..., 0] - g) * y[..., 2] + l * np.sin(y[..., 1] - g) * y[..., 3]


def double_support_forces(
    state: Any, u: Any, params: CompassGaitParams
) -> tuple[np.ndarray, np.ndarray]:
    """Ground forces on the two feet of a walker at rest on both of them.

    Both feet pinned and the walker still, the hip torque ``u`` (``+u`` on the swing leg)
    and gravity are carried by the feet: the swing-phase equation with a force ``F`` on the
    swing foot, ``M qdd + bias(q, 0) = B u + J^T F`` with ``qdd = 0`` and ``J`` the swing
    foot's `2 x 2` Jacobian, gives ``F = J^-T (G(q) - B u)``; the stance foot carries the
    rest of the weight, ``F_st = (m_h + 2 m) g e_y - F``. Friction is assumed to hold the
    feet. The normal components do not depend on ``u``: the hip torque is internal, and
    the friction forces act along the slope through both feet, so the walker's moment
    balance about a foot fixes the other foot's normal force by gravity alone. Both are
    positive while the centre of mass lies between the feet: a rest lasts.

    Args:
        state: `... x 4` stance/swing state (the velocities are not used).
        u: `...` (or scalar) hip torque.
        params: walker parameters.

    Returns:
        ``(swing, stance)``: `... x 2` forces on the swing and the stance foot in the slope
        frame ``[along, normal]`` (N).
    """
    y = _as_state(state)
    u = np.asarray(u, dtype=np.float64)
    p = params
    th_st, th_sw = y[..., 0], y[..., 1]
    # 1. J^T F = G(q) - B u = -M(q) qdd_0, qdd_0 the swing phase's accelerations at rest.
    still = np.stack(np.broadcast_arrays(th_st, th_sw, 0.0 * th_st, 0.0 * th_st), axis=-1)
    r1, r2 = np.moveaxis(
        -(mass_matrix(still, p) @ swing_dynamics(still, u, p)[..., 2:, None])[..., 0], -1, 0
    )
    # 2. J = l [[cos th_st, -cos th_sw], [-sin th_st, sin th_sw]] (rows x, y); solve J^T F = r.
    j11, j12 = p.l * np.cos(th_st), -p.l * np.cos(th_sw)
    j21, j22 = -p.l * np.sin(th_st), p.l * np.sin(th_sw)
    det = j11 * j22 - j12 * j21  # = l^2 sin(th_sw - th_st)
    fx = (j22 * r1 - j21 * r2) / det
    fy = (j11 * r2 - j12 * r1) / det
    # 3. The stance foot carries the rest; both into the slope frame.
    weight = (p.m_h + 2.0 * p.m) * p.g
    sx, sy = -fx, weight - fy
    cg, sg = math.cos(p.gamma), math.sin(p.gamma)

    def slope(x: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.stack(np.broadcast_arrays(cg * x - sg * z, sg * x + cg * z), axis=-1)

    return slope(fx, fy), slope(sx, sy)


def _lands_on_both_feet(post: np.ndarray, kind: str, params: CompassGaitParams) -> bool:
    """Whether an impact ends at rest on both feet (``params.double_support``).

    The foot left behind lifts off if :func:`impact_map` moves it off the slope; if it
    would move into the slope it takes an impulse too, and with both feet pinned the
    walker stops. After a rear-foot strike a lift-off slower than ``params.rest_speed``
    is a rest as well: a rocking between the feet loses speed at every strike, in ever
    shorter swings, and is cut off there rather than followed to the end.
    """
    v = float(swing_foot_lift_rate(post, params))
    return v < (params.rest_speed if kind == "rear" else 0.0)


def at_rest(state: Any, params: CompassGaitParams) -> bool:
    """Whether a state is a rest in double support (with ``params.double_support``).

    Both leg rates exactly zero, both feet on the slope (``|guard| <= 1e-9``) and apart by
    more than ``alpha_min``: what an impact without lift-off leaves.

    Args:
        state: `4` stance/swing state.
        params: walker parameters.

    Returns:
        True at such a rest.
    """
    if not params.double_support:  # simulate asks at every event: no work for the paper's walker
        return False
    y = _as_state(state).reshape(4)
    return bool(
        y[2] == 0.0
        and y[3] == 0.0
        and abs(heel_strike_guard(y, params)) <= _REST_GUARD
        and abs(y[1] - y[0]) > params.alpha_min
    )


def point_mass_kinematics(state: Any, params: CompassGaitParams) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities of the three point masses relative to the stance foot.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        ``(positions, velocities)``, each `... x 3 x 2` in the world axes (x forward, y up),
        masses ordered ``[stance-leg mass, hip, swing-leg mass]``.
    """
    y = _as_state(state)
    p = params
    th_st, th_sw, d_st, d_sw = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    e_st = np.stack([np.sin(th_st), np.cos(th_st)], axis=-1)  # stance foot -> hip
    e_sw = np.stack([np.sin(th_sw), np.cos(th_sw)], axis=-1)  # swing foot -> hip
    de_st = np.stack([np.cos(th_st), -np.sin(th_st)], axis=-1) * d_st[..., None]
    de_sw = np.stack([np.cos(th_sw), -np.sin(th_sw)], axis=-1) * d_sw[..., None]
    r_hip = p.l * e_st
    v_hip = p.l * de_st
    positions = np.stack([p.a * e_st, r_hip, r_hip - p.b * e_sw], axis=-2)
    velocities = np.stack([p.a * de_st, v_hip, v_hip - p.b * de_sw], axis=-2)
    return positions, velocities


def swing_foot_position(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Swing foot position relative to the stance foot, world axes.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `... x 2` position ``l [sin th_st - sin th_sw, cos th_st - cos th_sw]``.
    """
    y = _as_state(state)
    return params.l * np.stack(
        [np.sin(y[..., 0]) - np.sin(y[..., 1]), np.cos(y[..., 0]) - np.cos(y[..., 1])], axis=-1
    )


def kinetic_energy(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Kinetic energy ``dq^T M(q) dq / 2`` of the swing phase.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `...` kinetic energy (J).
    """
    y = _as_state(state)
    p = params
    th_st, th_sw, d_st, d_sw = y[..., 0], y[..., 1], y[..., 2], y[..., 3]
    m11 = (p.m_h + p.m) * p.l**2 + p.m * p.a**2
    m12 = -p.m * p.l * p.b * np.cos(th_sw - th_st)
    m22 = p.m * p.b**2
    return 0.5 * (m11 * d_st**2 + 2.0 * m12 * d_st * d_sw + m22 * d_sw**2)


def potential_energy(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Gravitational potential energy, zero at the height of the stance foot.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `...` potential energy ``g [(m_h l + m (a + l)) cos th_st - m b cos th_sw]`` (J).
    """
    y = _as_state(state)
    p = params
    return p.g * (
        (p.m_h * p.l + p.m * (p.a + p.l)) * np.cos(y[..., 0]) - p.m * p.b * np.cos(y[..., 1])
    )


def mechanical_energy(state: Any, params: CompassGaitParams) -> np.ndarray:
    """Total mechanical energy (kinetic plus potential), conserved in a torque-free swing.

    With a hip torque its rate is ``u (dth_sw - dth_st)``.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        `...` energy (J).
    """
    return kinetic_energy(state, params) + potential_energy(state, params)


def angular_momentum(state: Any, params: CompassGaitParams, point: Any = (0.0, 0.0)) -> np.ndarray:
    """Angular momentum of the whole walker about a point (counter-clockwise positive).

    ``H = sum_i m_i (r_i - point) x v_i`` over the three point masses (the legs are modelled
    as point masses, so there is no rotational inertia term).

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.
        point: `... x 2` (or `2`) point, relative to the stance foot, world axes.

    Returns:
        `...` angular momentum (kg m^2 / s).
    """
    r, v = point_mass_kinematics(state, params)
    p = params
    masses = np.array([p.m, p.m_h, p.m])
    d = r - np.asarray(point, dtype=np.float64)[..., None, :]
    cross = d[..., 0] * v[..., 1] - d[..., 1] * v[..., 0]
    return np.sum(masses * cross, axis=-1)


def hip_kinematics(state: Any, params: CompassGaitParams) -> dict[str, np.ndarray]:
    """Hip position and velocity relative to the stance foot, in world and slope frames.

    Args:
        state: `... x 4` stance/swing state.
        params: walker parameters.

    Returns:
        Dict of `... x 2` arrays: ``position`` ``l [sin th_st, cos th_st]`` and ``velocity``
        ``l dth_st [cos th_st, -sin th_st]`` (world axes), ``position_slope`` and
        ``velocity_slope`` (``[along, normal]``, along = forward/uphill for ``gamma < 0``).
    """
    y = _as_state(state)
    p = params
    th, dth = y[..., 0], y[..., 2]
    rel = th - p.gamma
    return {
        "position": p.l * np.stack([np.sin(th), np.cos(th)], axis=-1),
        "velocity": p.l * dth[..., None] * np.stack([np.cos(th), -np.sin(th)], axis=-1),
        "position_slope": p.l * np.stack([np.sin(rel), np.cos(rel)], axis=-1),
        "velocity_slope": p.l * dth[..., None] * np.stack([np.cos(rel), -np.sin(rel)], axis=-1),
    }


def walker_geometry(
    state: Any, stance: Any, stance_foot_s: Any, params: CompassGaitParams
) -> dict[str, np.ndarray]:
    """World positions of the feet and the hip (x forward, y up; origin on the slope).

    Args:
        state: `... x 4` stance/swing state.
        stance: `...` (or scalar) ``"left"``/``"right"``, the stance leg.
        stance_foot_s: `...` (or scalar) position of the stance foot along the slope (m).
        params: walker parameters.

    Returns:
        Dict of `... x 2` arrays: ``stance_foot``, ``hip``, ``swing_foot``, ``left_foot``,
        ``right_foot``.
    """
    y = _as_state(state)
    s = np.asarray(stance_foot_s, dtype=np.float64)
    e_s = np.array([math.cos(params.gamma), -math.sin(params.gamma)])
    foot = s[..., None] * e_s
    hip = foot + params.l * np.stack([np.sin(y[..., 0]), np.cos(y[..., 0])], axis=-1)
    swing = hip - params.l * np.stack([np.sin(y[..., 1]), np.cos(y[..., 1])], axis=-1)
    left = (np.asarray(stance) == "left")[..., None]
    foot, swing = np.broadcast_arrays(foot, swing)
    return {
        "stance_foot": foot,
        "hip": hip,
        "swing_foot": swing,
        "left_foot": np.where(left, foot, swing),
        "right_foot": np.where(left, swing, foot),
    }


def stance_swing_to_left_right(state: Any, stance: str) -> np.ndarray:
    """Relabel a stance/swing state ``[th_st, th_sw, dth_st, dth_sw]`` as ``[q_l, q_r, dq_l, dq_r]``.

    Args:
        state: `... x 4` stance/swing state.
        stance: ``"left"`` or ``"right"``, the leg in stance.

    Returns:
        `... x 4` left/right state (a new array).
    """
    y = _as_state(state)
    _check_stance(stance)
    return y.copy() if stance == "left" else y[..., [1, 0, 3, 2]]


def left_right_to_stance_swing(state: Any, stance: str) -> np.ndarray:
    """Inverse of :func:`stance_swing_to_left_right` (the relabelling is its own inverse).

    Args:
        state: `... x 4` left/right state ``[q_l, q_r, dq_l, dq_r]``.
        stance: ``"left"`` or ``"right"``, the leg in stance.

    Returns:
        `... x 4` stance/swing state (a new array).
    """
    return stance_swing_to_left_right(state, stance)


def _check_stance(stance: Any) -> None:
    if stance not in ("left", "right"):
        raise ValueError(f"stance must be 'left' or 'right', got {stance!r}")


# ----------------------------------------------------------------------------------------------
# Hybrid integration
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Impact:
    """One heel strike.

    Attributes:
        t: time of the strike (s).
        pre: `4` stance/swing state just before the strike.
        post: `4` stance/swing state just after it (new roles).
        step_length: distance along the slope from the old to the new stance foot (m).
        kind: ``"heel"``, a heel strike of the swing foot ahead; with
            ``params.double_support`` also ``"rear"``, the swing foot striking behind the
            stance foot (a walker rolling back).
    """

    t: float
    pre: np.ndarray
    post: np.ndarray
    step_length: float
    kind: str = "heel"


@dataclass(frozen=True)
class FlowResult:
    """Result of :func:`simulate`.

    Attributes:
        state: `4` stance/swing state at ``t`` (in the roles after the last impact).
        t: time reached (equals the requested end time unless ``completed`` is False).
        impacts: heel strikes in time order.
        completed: False when the integration stopped early (``max_impacts`` reached).
    """

    state: np.ndarray
    t: float
    impacts: list[Impact] = field(default_factory=list)
    completed: bool = True


def simulate(
    state: Any,
    duration: float,
    u: float,
    params: CompassGaitParams,
    *,
    t0: float = 0.0,
    torque_follows_swing: bool = True,
    detect_impacts: bool = True,
    max_impacts: int | None = 20,
    rtol: float = 1e-9,
    atol: float = 1e-10,
) -> FlowResult:
    """Integrate the hybrid dynamics for ``duration`` seconds with a constant hip torque.

    ``solve_ivp`` (DOP853) runs with a terminal event on the guard ``2 gamma - th_st - th_sw``
    (math.md Sec. 8). A downward crossing with the swing foot at least ``alpha_min`` ahead
    (``th_sw - th_st < -alpha_min``) is a heel strike: the impact map is applied and
    integration restarts from the post-impact state, so any number of strikes inside the
    interval is handled. Other downward crossings (the swing foot touching the slope behind
    or within ``alpha_min`` of the stance foot) are ignored, the foot is assumed to clear the
    ground, and the next strike needs the guard to become positive again first. Whether the
    walker is "armed" follows from the state (the sign of the guard), so no hidden flag is
    carried between calls. With ``params.double_support`` an impact may end at rest on
    both feet, and a rest lasts to the end of the interval; a swing foot behind the stance
    foot that comes down on the slope while the hip rolls back strikes it too
    (:class:`CompassGaitParams`).

    Args:
        state: `4` stance/swing state at ``t0``.
        duration: integration time (s), ``>= 0``.
        u: hip torque held constant over the interval (zero-order hold), acting ``+u`` on the
            swing leg at ``t0``.
        params: walker parameters.
        t0: start time (only shifts the reported times).
        torque_follows_swing: if True the torque stays on whichever leg is swinging; if False
            it stays on the same physical leg (a motor fixed between the legs), so its sign in
            stance/swing coordinates flips at every strike.
        detect_impacts: if False, integrate the swing phase only (no events), e.g. to check
            energy conservation.
        max_impacts: stop early (``completed=False``) after this many strikes (guards against
            a Zeno-like chatter of a collapsing walker); None for no limit.
        rtol: relative tolerance of the integrator.
        atol: absolute tolerance of the integrator.

    Returns:
        A :class:`FlowResult`.
    """
    y = np.array(_as_state(state), dtype=np.float64).reshape(4)
    if not np.all(np.isfinite(y)):
        raise ValueError(f"state must be finite, got {y}")
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f"duration must be finite and non-negative, got {duration}")
    rhs = _make_rhs(params)
    down, up = _guard_events(params)
    t, t_end = float(t0), float(t0) + float(duration)
    u = float(u)
    impacts: list[Impact] = []

    def strike(t_s: float, pre: np.ndarray, kind: str = "heel") -> np.ndarray:
        g = params.gamma
        step = params.l * (math.sin(pre[0] - g) - math.sin(pre[1] - g))
        post = impact_map(pre, params) if kind == "heel" else _plastic_impact(pre, params)
        if params.double_support and _lands_on_both_feet(post, kind, params):
            post = np.array([post[0], post[1], 0.0, 0.0])  # it lands on both feet: a rest
        impacts.append(Impact(t=t_s, pre=pre, post=post, step_length=step, kind=kind))
        return post

    # 1. A state exactly on the guard, moving down with the swing foot ahead, strikes now.
    g0 = 2.0 * params.gamma - y[0] - y[1]
    if detect_impacts and abs(g0) <= _GUARD_ZERO and -(y[2] + y[3]) < 0 and _is_strike(y, params):
        y = strike(t, y)
        if not torque_follows_swing:
            u = -u
    armed = _armed(y, params)
    # 2. Integrate to the end of the interval, stopping at every guard crossing: a downward
    #    crossing with the swing foot ahead is a heel strike (impact map, then restart); any
    #    other downward crossing is ignored until the guard has become positive again.
    while t < t_end:
        if detect_impacts and at_rest(y, params):
            # 2a. At rest on both feet it stays: the hip torque cannot lift a foot (the feet's
            #     normal forces do not depend on it, double_support_forces).
            t = t_end
            break
        events = ([down] if armed else [up]) if detect_impacts else None
        sol = solve_ivp(
            rhs, (t, t_end), y, method="DOP853", events=events, args=(u,), rtol=rtol, atol=atol
        )
        if sol.status == -1:
            raise RuntimeError(f"compass gait integration failed: {sol.message}")
        if sol.status != 1:
            y = sol.y[:, -1].copy()
            t = t_end
            break
        t = float(sol.t_events[0][0])
        y = sol.y_events[0][0].copy()
        if not armed:
            # 2b. An upward crossing re-arms. In double support it is also a strike when a
            #     swing foot behind comes down on the slope while the hip rolls back (with
            #     the hip moving forward it is a scuff, ignored).
            armed = True
            if not (params.double_support and y[1] - y[0] > params.alpha_min and y[2] < 0.0):
                continue
            kind = "rear"
        elif _is_strike(y, params):
            kind = "heel"
        else:
            armed = False
            continue
        # 3. A strike: map the state and swap the roles of the legs.
        y = strike(t, y, kind)
        if not torque_follows_swing:
            u = -u
        armed = _armed(y, params)
        if max_impacts is not None and len(impacts) >= max_impacts:
            return FlowResult(state=y, t=t, impacts=impacts, completed=t >= t_end)
    return FlowResult(state=y, t=t, impacts=impacts, completed=True)


def poincare_map(
    state: Any,
    params: CompassGaitParams,
    *,
    u: float = 0.0,
    max_time: float = 5.0,
    rtol: float = 1e-12,
    atol: float = 1e-12,
) -> tuple[np.ndarray, float, float]:
    """Step-to-step map from one post-impact state to the next.

    Args:
        state: `4` stance/swing state just after a heel strike.
        params: walker parameters.
        u: constant hip torque on the swing leg.
        max_time: give up (ValueError) when no heel strike happens within this time.
        rtol: relative tolerance of the integrator.
        atol: absolute tolerance of the integrator.

    Returns:
        ``(next_state, step_period, step_length)``: `4` next post-impact state, time to the
        strike (s) and distance along the slope between the feet at the strike (m).
    """
    res = simulate(state, max_time, u, params, max_impacts=1, rtol=rtol, atol=atol)
    if not res.impacts:
        raise ValueError(f"no heel strike within {max_time} s from state {np.asarray(state)}")
    imp = res.impacts[0]
    return imp.post, imp.t, imp.step_length


@dataclass(frozen=True)
class FixedPoint:
    """A period-one gait (fixed point of the step-to-step map).

    Attributes:
        state: `4` post-impact stance/swing state.
        period: step period (s).
        step_length: step length along the slope (m).
        residual: max-norm of ``P(state) - state``.
        eigenvalues: `3` eigenvalues of the Jacobian of the map restricted to the section
            (all inside the unit circle: the gait is stable).
        iterations: Newton iterations used.
    """

    state: np.ndarray
    period: float
    step_length: float
    residual: float
    eigenvalues: np.ndarray
    iterations: int


def find_passive_fixed_point(
    params: CompassGaitParams,
    guess: Any = PASSIVE_FIXED_POINT,
    *,
    u: float = 0.0,
    tol: float = 1e-11,
    max_iter: int = 20,
    fd_step: float = 1e-6,
) -> FixedPoint:
    """Refine a period-one gait by Newton's method on the Poincare map.

    The section is the post-impact set ``th_st + th_sw = 2 gamma``; it is parametrised by
    ``z = [th_st, dth_st, dth_sw]`` (``th_sw = 2 gamma - th_st``) and Newton's method solves
    ``P(z) - z = 0`` with a central finite-difference Jacobian.

    Args:
        params: walker parameters (``gamma > 0`` for a passive gait).
        guess: `4` post-impact stance/swing state near the gait.
        u: constant hip torque.
        tol: stop when the max-norm of the Newton update is below this.
        max_iter: maximum number of Newton iterations.
        fd_step: finite-difference step.

    Returns:
        A :class:`FixedPoint`.
    """
    two_gamma = 2.0 * params.gamma

    def lift(z: np.ndarray) -> np.ndarray:
        return np.array([z[0], two_gamma - z[0], z[1], z[2]])

    def f(z: np.ndarray) -> np.ndarray:
        nxt, _, _ = poincare_map(lift(z), params, u=u)
        return nxt[[0, 2, 3]]

    g0 = np.asarray(guess, dtype=np.float64)
    z = np.array([g0[0], g0[2], g0[3]])
    jac = np.eye(3)
    iterations = 0
    # 1. Newton iterations with a central-difference Jacobian of P(z) - z.
    for iterations in range(1, max_iter + 1):  # noqa: B007 (reported below)
        fz = f(z)
        jac = np.empty((3, 3))
        for j in range(3):
            h = np.zeros(3)
            h[j] = fd_step
            jac[:, j] = (f(z + h) - f(z - h)) / (2.0 * fd_step)
        delta = np.linalg.solve(jac - np.eye(3), -(fz - z))
        z = z + delta
        if np.max(np.abs(delta)) < tol:
            break
    # 2. Report the gait at the refined point.
    y = lift(z)
    nxt, period, length = poincare_map(y, params, u=u)
    return FixedPoint(
        state=y,
        period=period,
        step_length=length,
        residual=float(np.max(np.abs(nxt - y))),
        eigenvalues=np.linalg.eigvals(jac),
        iterations=iterations,
    )


# ----------------------------------------------------------------------------------------------
# Gymnasium environment
# ----------------------------------------------------------------------------------------------

_COORDINATES = ("left_right", "stance_swing")


class CompassGaitEnv(gymnasium.Env):
    """Compass gait walker on a slope as a Gymnasium environment (paper Sec. III-A).

    Observation (`4`, float64): with ``coordinates="left_right"`` (default) the paper's
    ``x = [q_l, q_r, dq_l, dq_r]`` (leg angles from the true vertical, forward positive; the
    stance leg is in ``info["stance"]``); with ``coordinates="stance_swing"``
    ``[th_st, th_sw, dth_st, dth_sw]``. The observation space bounds (``|angle| <= 2 pi``,
    ``|rate| <= 200 rad/s``) are far outside anything a walker that has not fallen reaches; an
    observation is clipped to them, which can only happen after a fall.

    Action (`1`): hip torque (N m) in ``[-max_torque, max_torque]`` (or ``[-1, 1]`` times
    ``max_torque`` with ``normalized_actions=True``), held constant over the control period
    ``dt``. Out-of-range values are clipped to the limits (the motor saturates); NaN/inf,
    non-numeric values or a shape other than `1` (or a scalar) raise ValueError/TypeError. The
    torque acts in the observation's coordinates as ``B u`` with ``B = [-1, 1]^T``: in
    ``left_right`` coordinates ``+u`` on the right leg and ``-u`` on the left leg whatever the
    stance (a motor fixed between the legs, so the sign keeps its meaning through heel strikes
    inside a control period); in ``stance_swing`` coordinates ``+u`` on the swing leg.

    Control period: ``dt = 0.05`` s by default. The passive step takes about 0.73 s, so a step
    spans about 15 control periods: enough torque updates to shape a swing (the swing leg's
    pendulum time scale is ``sqrt(b / g) ~ 0.23`` s) and, as a heel strike falls inside one
    transition, only ~1 in 15 GP training pairs contains the velocity jump. A larger ``dt``
    (0.1 s: ~7 per step) makes the torque too coarse and the transitions strongly nonlinear;
    a smaller one (0.02 s) makes PILCO's horizon longer (a 5 s horizon is 100 moment-matching
    steps at 0.05 s, 250 at 0.02 s) and its cost grows linearly with the number of steps.

    Episode end: ``terminated`` when the walker has fallen at the end of a control period
    (hip lower than ``params.min_hip_height`` above the slope, a leg beyond
    ``params.max_leg_angle`` from the vertical, or more than ``max_impacts_per_step`` heel
    strikes in one period); ``truncated`` after ``max_episode_steps`` control periods (if
    given). The fall test is on the state at the end of each period, so every transition
    spans exactly ``dt`` (good for dynamics-model learning) except a Zeno-like chatter.

    Reward: the hip's displacement along the slope during the period (m), so the return is
    the distance walked (uphill for ``gamma < 0``). PILCO uses its own cost on the state.

    Info: ``stance`` ("left"/"right"), ``time`` (s), ``steps`` (heel strikes since reset,
    of the swing foot ahead), ``impacts`` (contacts in this period: heel strikes and, with
    ``params.double_support``, rear-foot strikes), ``distance`` (hip displacement along
    the slope since reset, m), ``hip_position``/``hip_velocity`` (`2`, world x forward / y
    up, origin at the stance foot at reset), ``hip_position_slope``/``hip_velocity_slope``
    (`2`, along / normal to the slope), ``hip_height`` (above the slope, m),
    ``stance_foot`` (`2` world position), ``stance_foot_s`` (its position along the slope),
    ``state_stance_swing`` (`4`), ``state_left_right`` (`4`), ``fall`` ("" or the reason:
    "hip_height", "leg_angle", "impacts"), ``at_rest`` (at rest on both feet, only with
    ``params.double_support``).

    Reset: ``reset(seed=..., options={"state": x, "stance": "left"})`` places the walker at
    ``x`` (in the env's coordinates) with the given stance leg; without a state it samples
    ``N(initial_mean, initial_cov)`` with the left leg in stance. Any finite state is accepted
    (the swing foot may start below the slope, like the paper's initial state, where it is
    0.03 m below the slope behind the stance foot: the foot is assumed to clear the ground).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        params: CompassGaitParams | None = None,
        *,
        dt: float = 0.05,
        coordinates: str = "left_right",
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        normalized_actions: bool = False,
        initial_mean: Any = None,
        initial_cov: Any = None,
        rtol: float = 1e-9,
        atol: float = 1e-10,
        max_impacts_per_step: int = 10,
        render_width: int = 480,
        render_height: int = 360,
    ) -> None:
        super().__init__()
        if params is None:
            params = CompassGaitParams()
        if not isinstance(params, CompassGaitParams):
            raise TypeError(f"params must be a CompassGaitParams, got {type(params).__name__}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number, got {dt!r}")
        if coordinates not in _COORDINATES:
            raise ValueError(f"coordinates must be one of {_COORDINATES}, got {coordinates!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if max_episode_steps is not None and (
            not isinstance(max_episode_steps, int) or max_episode_steps < 1
        ):
            raise ValueError(
                f"max_episode_steps must be a positive int or None, got {max_episode_steps!r}"
            )
        if not isinstance(max_impacts_per_step, int) or max_impacts_per_step < 1:
            raise ValueError(
                f"max_impacts_per_step must be a positive int, got {max_impacts_per_step!r}"
            )
        self.params = params
        self.dt = float(dt)
        self.coordinates = coordinates
        self.render_mode = render_mode
        self.max_episode_steps = max_episode_steps
        self.normalized_actions = bool(normalized_actions)
        self.rtol, self.atol = float(rtol), float(atol)
        self.max_impacts_per_step = max_impacts_per_step
        self.render_size = (int(render_width), int(render_height))
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.dt}

        # 1. Initial state distribution (in the env's coordinates, left leg in stance).
        mean = PAPER_INITIAL_MEAN if initial_mean is None else initial_mean
        self.initial_mean = np.array(mean, dtype=np.float64)
        if self.initial_mean.shape != (4,) or not np.all(np.isfinite(self.initial_mean)):
            raise ValueError(f"initial_mean must be 4 finite numbers, got {mean!r}")
        cov = PAPER_INITIAL_VARIANCE * np.eye(4) if initial_cov is None else initial_cov
        self.initial_cov = np.array(cov, dtype=np.float64)
        if self.initial_cov.shape != (4, 4) or not np.allclose(
            self.initial_cov, self.initial_cov.T
        ):
            raise ValueError(f"initial_cov must be a symmetric 4 x 4 matrix, got {cov!r}")
        try:
            self._initial_chol = np.linalg.cholesky(self.initial_cov)
        except np.linalg.LinAlgError:
            w, v = np.linalg.eigh(self.initial_cov)
            if np.min(w) < -1e-12 * max(1.0, np.max(np.abs(w))):
                raise ValueError("initial_cov must be positive semi-definite") from None
            self._initial_chol = v * np.sqrt(np.clip(w, 0.0, None))

        # 2. Spaces.
        high = self.params.max_torque if not self.normalized_actions else 1.0
        self.action_space = spaces.Box(-high, high, shape=(1,), dtype=np.float32)
        self._obs_high = np.array([2 * np.pi, 2 * np.pi, 200.0, 200.0])
        self.observation_space = spaces.Box(-self._obs_high, self._obs_high, dtype=np.float64)

        # 3. Hybrid state (set by reset).
        self._y = np.zeros(4)  # stance/swing state
        self._stance = "left"
        self._foot_s = 0.0  # stance foot position along the slope
        self._hip_s0 = 0.0
        self._time = 0.0
        self._steps = 0
        self._elapsed = 0
        self._last_impacts = 0
        self._fall = ""
        self._renderer: Any = None

    # -- helpers ---------------------------------------------------------------------------

    def _observation(self) -> np.ndarray:
        x = (
            self._y
            if self.coordinates == "stance_swing"
            else stance_swing_to_left_right(self._y, self._stance)
        )
        return np.clip(x, -self._obs_high, self._obs_high).astype(np.float64)

    def _hip_s(self) -> float:
        return self._foot_s + self.params.l * math.sin(self._y[0] - self.params.gamma)

    def _fall_reason(self) -> str:
        p = self.params
        if p.l * math.cos(self._y[0] - p.gamma) < p.min_hip_height:
            return "hip_height"
        if max(abs(self._y[0]), abs(self._y[1])) > p.max_leg_angle:
            return "leg_angle"
        return ""

    def _info(self) -> dict[str, Any]:
        p = self.params
        hip = hip_kinematics(self._y, p)
        e_s = np.array([math.cos(p.gamma), -math.sin(p.gamma)])
        foot = self._foot_s * e_s
        return {
            "stance": self._stance,
            "time": float(self._time),
            "steps": int(self._steps),
            "impacts": int(self._last_impacts),
            "distance": float(self._hip_s() - self._hip_s0),
            "hip_position": foot + hip["position"],
            "hip_velocity": hip["velocity"],
            "hip_position_slope": np.array([self._foot_s, 0.0]) + hip["position_slope"],
            "hip_velocity_slope": hip["velocity_slope"],
            "hip_height": float(hip["position_slope"][1]),
            "stance_foot": foot,
            "stance_foot_s": float(self._foot_s),
            "state_stance_swing": self._y.copy(),
            "state_left_right": stance_swing_to_left_right(self._y, self._stance),
            "fall": self._fall,
            "at_rest": at_rest(self._y, p),
        }

    def _parse_action(self, action: Any) -> float:
        if isinstance(action, (str, bytes)) or action is None:
            raise TypeError(f"action must be numeric, got {type(action).__name__}")
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise TypeError(f"action must be numeric, got {action!r}") from e
        if a.shape not in ((), (1,)):
            raise ValueError(f"action must have shape (1,) (one hip torque), got shape {a.shape}")
        value = float(a.reshape(()))
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value}")
        high = 1.0 if self.normalized_actions else self.params.max_torque
        value = min(max(value, -high), high)  # saturate, as the motor would
        return value * self.params.max_torque if self.normalized_actions else value

    # -- Gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the walker (see the class docstring for ``options``).

        Args:
            seed: seed of the environment's random number generator.
            options: optional dict with ``"state"`` (`4`, env coordinates) and ``"stance"``.

        Returns:
            ``(observation, info)``, observation `4`.
        """
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = set(options) - {"state", "stance"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; allowed: 'state', 'stance'")
        stance = options.get("stance", "left")
        _check_stance(stance)
        # 1. The state in the env's coordinates: given, or sampled from the initial distribution.
        if options.get("state") is not None:
            x = np.array(options["state"], dtype=np.float64)
            if x.shape != (4,) or not np.all(np.isfinite(x)):
                raise ValueError(
                    f"options['state'] must be 4 finite numbers, got {options['state']!r}"
                )
        else:
            x = self.initial_mean + self._initial_chol @ self.np_random.standard_normal(4)
        y = x if self.coordinates == "stance_swing" else left_right_to_stance_swing(x, stance)
        self._y = np.array(y, dtype=np.float64)
        self._stance = stance
        self._foot_s = 0.0
        self._hip_s0 = self._hip_s()
        self._time = 0.0
        self._steps = 0
        self._elapsed = 0
        self._last_impacts = 0
        self._fall = ""
        return self._observation(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply a hip torque for one control period ``dt``.

        Args:
            action: `1` hip torque (clipped to the action space).

        Returns:
            ``(observation, reward, terminated, truncated, info)``, observation `4`.
        """
        u = self._parse_action(action)
        # 1. The torque on the swing leg at the start of the period (B u in observation coordinates).
        u_swing = u if (self.coordinates == "stance_swing" or self._stance == "left") else -u
        hip_s_before = self._hip_s()
        res = simulate(
            self._y,
            self.dt,
            u_swing,
            self.params,
            t0=self._time,
            torque_follows_swing=self.coordinates == "stance_swing",
            max_impacts=self.max_impacts_per_step + 1,
            rtol=self.rtol,
            atol=self.atol,
        )
        # 2. Book-keeping of the strikes: stance foot moves to the old swing foot.
        for imp in res.impacts:
            self._foot_s += imp.step_length
            self._stance = "right" if self._stance == "left" else "left"
        self._y = res.state
        self._time = res.t
        self._steps += sum(imp.kind == "heel" for imp in res.impacts)
        self._last_impacts = len(res.impacts)
        self._elapsed += 1
        # 3. Fall test on the final state.
        self._fall = (
            "impacts" if len(res.impacts) > self.max_impacts_per_step else self._fall_reason()
        )
        terminated = bool(self._fall)
        truncated = bool(
            not terminated
            and self.max_episode_steps is not None
            and self._elapsed >= self.max_episode_steps
        )
        reward = float(self._hip_s() - hip_s_before)
        return self._observation(), reward, terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """Draw the walker (``render_mode="rgb_array"``).

        Returns:
            `H x W x 3` uint8 image, or None without a render mode.
        """
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from walkers.rendering import CompassGaitRenderer

            self._renderer = CompassGaitRenderer(self.params, *self.render_size)
        return self._renderer.draw(
            self._y, self._stance, self._foot_s, time=self._time, steps=self._steps
        )

    def close(self) -> None:
        """Release the renderer (safe to call more than once)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def collect_rollout(
    env: CompassGaitEnv,
    policy: Callable[[np.ndarray], Any] | None = None,
    steps: int = 200,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    stop_on_termination: bool = True,
    swing_torque: Callable[[np.ndarray], float] | None = None,
) -> dict[str, Any]:
    """Run one episode and stack what is needed for plots and :func:`log_compass_gait_rollout`.

    Args:
        env: the environment (its coordinates are used for ``states``), or a wrapper of
            it with the same ``reset``/``step``/``info`` and a ``coordinates`` attribute.
        policy: ``observation `4` -> action``; None applies zero torque.
        steps: maximum number of control periods.
        seed: reset seed.
        options: reset options.
        stop_on_termination: stop at ``terminated`` or ``truncated``.
        swing_torque: instead of ``policy``, the torque on the swing leg as a function of
            the stance/swing state `4` (``info["state_stance_swing"]``), applied with the
            sign that the env's coordinates need (``+u`` is on the right leg in
            left/right coordinates).

    Returns:
        Dict with ``times`` `T`, ``states`` `T x 4` (env coordinates), ``states_stance_swing``
        `T x 4`, ``stance`` `T` (str), ``stance_foot`` `T x 2`, ``stance_foot_s`` `T`,
        ``actions`` `T-1 x 1`, ``rewards`` `T-1`, ``steps`` `T` (heel strikes so far),
        ``terminated`` (bool) and ``final_info`` (the last ``info`` dict: distance, fall,
        hip velocity, ...), with ``T - 1`` the number of control periods run.
    """
    obs, info = env.reset(seed=seed, options=options)
    rec: dict[str, list[Any]] = {
        k: [] for k in ("times", "states", "ss", "stance", "foot", "fs", "steps")
    }
    actions, rewards = [], []

    def push(o: np.ndarray, i: dict[str, Any]) -> None:
        rec["times"].append(i["time"])
        rec["states"].append(o)
        rec["ss"].append(i["state_stance_swing"])
        rec["stance"].append(i["stance"])
        rec["foot"].append(i["stance_foot"])
        rec["fs"].append(i["stance_foot_s"])
        rec["steps"].append(i["steps"])

    push(obs, info)
    terminated = False
    for _ in range(steps):
        if swing_torque is not None:
            u = float(swing_torque(np.asarray(info["state_stance_swing"])))
            if env.coordinates == "left_right" and info["stance"] == "right":
                u = -u
            a = np.array([u])
        elif policy is None:
            a = np.zeros(1)
        else:
            a = np.asarray(policy(obs), dtype=np.float64).reshape(1)
        obs, r, terminated, truncated, info = env.step(a)
        actions.append(a)
        rewards.append(r)
        push(obs, info)
        if stop_on_termination and (terminated or truncated):
            break
    return {
        "times": np.array(rec["times"]),
        "states": np.array(rec["states"]),
        "states_stance_swing": np.array(rec["ss"]),
        "stance": np.array(rec["stance"]),
        "stance_foot": np.array(rec["foot"]),
        "stance_foot_s": np.array(rec["fs"]),
        "steps": np.array(rec["steps"]),
        "actions": np.array(actions).reshape(-1, 1),
        "rewards": np.array(rewards),
        "terminated": np.array(terminated),
        "final_info": info,
    }


ENV_ID = "walkers/CompassGait-v0"
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="walkers.compass_gait:CompassGaitEnv")
