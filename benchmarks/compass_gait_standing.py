"""Can the compass gait walker stand? An LQR at upright stands, on the true walker.

Fig. 4 of the paper has the walker stop and stand upright under a cost on the hip height
alone. This walker stands on one point foot (the model has no double support: a contact
of the swing foot more than ``alpha_min`` ahead is a heel strike, which swaps the legs),
so to stand it must balance the stance leg upright, an inverted pendulum actuated only
through the hip torque's reaction on the swing leg, with the torque held for each 0.1 s
control period and bounded to 20 N m. For each swing-leg angle given, the script
finds the stand with that swing leg held still (the torque that holds it, the stance
angle that puts the walker's centre of mass over the foot), linearises the swing-phase
dynamics (``walkers.compass_gait.swing_dynamics``) there, discretises them for the
control period (zero-order hold), computes the discrete LQR gain, and runs the walker
(``CompassGaitEnv``, stance/swing coordinates) under ``u = clip(u* - K (x - x*), -20, 20)``
from starts ``x* + N(0, s^2 I)`` for 10 s, counting the starts that end at the stand
without a heel strike (every state entry within 0.05 of it), those that struck, and
those that fell.

Usage::

    python benchmarks/compass_gait_standing.py
    python benchmarks/compass_gait_standing.py --starts 50 --swing-angles 0,-0.2,-0.4
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import scipy.linalg
import scipy.signal

from walkers.compass_gait import CompassGaitEnv, CompassGaitParams, swing_dynamics

#: LQR weights: the stance angle matters most (``diag(Q)``, ``R``)
Q_DIAG = (100.0, 10.0, 1.0, 1.0)
R_WEIGHT = 0.01


def stand(params: CompassGaitParams, swing_angle: float) -> tuple[np.ndarray, float]:
    """The stand ``(x*, u*)`` with the swing leg held still at ``swing_angle``."""
    g_stance = (params.m_h * params.l + params.m * (params.a + params.l)) * params.g
    g_swing = params.m * params.b * params.g
    u = g_swing * math.sin(swing_angle)
    return np.array([math.asin(u / g_stance), swing_angle, 0.0, 0.0]), u


def lqr(params: CompassGaitParams, x: np.ndarray, u: float, dt: float) -> tuple[np.ndarray, ...]:
    """``(poles, K, closed-loop spectral radius)`` of the swing phase at ``(x, u)``."""
    eps = 1e-6

    def f(x_, u_):
        return swing_dynamics(x_, u_, params)

    A = np.stack([(f(x + eps * e, u) - f(x - eps * e, u)) / (2 * eps) for e in np.eye(4)], 1)
    B = ((f(x, u + eps) - f(x, u - eps)) / (2 * eps))[:, None]
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(4), np.zeros((4, 1))), dt)
    R = np.array([[R_WEIGHT]])
    P = scipy.linalg.solve_discrete_are(Ad, Bd, np.diag(Q_DIAG), R)
    K = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
    radius = np.abs(np.linalg.eigvals(Ad - Bd @ K)).max()
    return np.linalg.eigvals(A), K, radius


def outcomes(
    x_star: np.ndarray,
    u_star: float,
    K: np.ndarray,
    spread: float,
    starts: int,
    dt: float,
    seconds: float,
) -> dict[str, int]:
    """What the LQR does from starts ``x* + N(0, spread^2 I)`` over ``seconds``.

    Returns:
        Counts of ``stood`` (no fall, no heel strike, every state entry within 0.05 of
        ``x*`` at the end), ``struck`` (a heel strike: the swing foot touched the slope
        ahead), ``fell`` (without a strike) and ``other``.
    """
    params = CompassGaitParams()
    env = CompassGaitEnv(params, dt=dt, coordinates="stance_swing")
    rng = np.random.default_rng(0)
    counts = {"stood": 0, "struck": 0, "fell": 0, "other": 0}
    for i in range(starts):
        x0 = x_star + rng.normal(0.0, spread, 4)
        obs, _ = env.reset(seed=i, options={"state": x0, "stance": "left"})
        info: dict = {}
        fell = False
        for _ in range(int(round(seconds / dt))):
            u = u_star - float((K @ (obs - x_star))[0])
            obs, _, terminated, _, info = env.step(
                np.array([np.clip(u, -params.max_torque, params.max_torque)])
            )
            if terminated:
                fell = True
                break
        if info.get("steps", 0) > 0:
            counts["struck"] += 1
        elif fell:
            counts["fell"] += 1
        elif float(np.abs(obs - x_star).max()) < 0.05:
            counts["stood"] += 1
        else:
            counts["other"] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--starts", type=int, default=20)
    p.add_argument("--spreads", default="0.003,0.01,0.03")
    p.add_argument("--swing-angles", default="0,-0.4", help="rad; negative: the swing leg ahead")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--dt", type=float, default=0.1)
    args = p.parse_args(argv)
    params = CompassGaitParams()
    spreads = [float(s) for s in args.spreads.split(",")]
    for angle in (float(a) for a in args.swing_angles.split(",")):
        x_star, u_star = stand(params, angle)
        poles, K, radius = lqr(params, x_star, u_star, args.dt)
        unstable = poles.real.max()
        print(
            f"stand x* = {np.round(x_star, 4)}, u* = {u_star:.2f} N m: unstable pole "
            f"{unstable:.2f}/s (x{math.exp(unstable * args.dt):.2f} per period)"
        )
        margin = (params.max_torque - abs(u_star)) / abs(K[0, 0])
        print(
            f"  LQR K = {np.round(K[0], 1)}, closed-loop radius {radius:.2f}; the torque "
            f"bound is reached at a stance-angle error of {margin:.4f} rad alone"
        )
        for s in spreads:
            c = outcomes(x_star, u_star, K, s, args.starts, args.dt, args.seconds)
            print(
                f"  starts x* + N(0, {s}^2 I), {args.seconds:g} s: stood {c['stood']}, "
                f"struck {c['struck']}, fell {c['fell']}, other {c['other']} (of {args.starts})"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
