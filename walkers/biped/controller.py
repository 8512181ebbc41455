"""A hip-torque oscillator that takes the biped from standing into running.

A phase oscillator ``phi(t)`` sets anti-phase hip-angle targets (left ``+``, right ``-``)::

    theta*_{l,r}(t) = theta0(t) +/- A(t) sin(phi(t)),   dphi/dt = 2 pi f(t),

and two hip PD servos track them:
``tau = kp (theta* - theta) + kd (dtheta* - dtheta)``, clipped to ``max_torque``.
Standing for ``t < t_start`` (``A = 0``, the PD holds the hips at ``stand_offset``), then
over ``t_ramp`` seconds the amplitude ``A`` rises from 0 to ``amplitude``, the mean hip angle
``theta0`` from ``stand_offset`` to ``offset`` and the frequency ``f`` from ``f_start`` to
``f_end`` (all with the same smoothstep ramp); afterwards they stay constant. The phase is
a closed-form function of time, so the controller is stateless and rate independent.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["HipOscillator"]


def _smoothstep_integral(s: float) -> float:
    """``int_0^s smoothstep(r) dr`` for ``s`` in [0, 1]: ``s^3 - s^4 / 2``."""
    return s**3 - 0.5 * s**4


@dataclasses.dataclass(frozen=True)
class HipOscillator:
    """Phase oscillator with hip PD servos (defaults: the tuned standing-to-running run).

    Attributes:
        t_start: standing time before the oscillation starts (s).
        t_ramp: duration of the amplitude and frequency ramps (s).
        amplitude: final hip-angle amplitude ``A`` (rad).
        f_start, f_end: oscillation frequency at the start and the end of the ramp (Hz).
        offset: mean hip angle ``theta0`` after the ramp (rad, > 0 is forward).
        stand_offset: hip angle while standing (rad).
        kp, kd: PD gains (N m/rad, N m s/rad).
        max_torque: torque limit (N m).
    """

    t_start: float = 1.0
    t_ramp: float = 4.0
    amplitude: float = 0.41
    f_start: float = 1.0
    f_end: float = 2.36
    offset: float = 0.12
    stand_offset: float = 0.04
    kp: float = 56.0
    kd: float = 0.32
    max_torque: float = 10.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not np.isfinite(v):
                raise TypeError(f"HipOscillator.{f.name} must be a finite number, got {v!r}")
        for name in ("t_ramp", "max_torque"):
            if getattr(self, name) <= 0:
                raise ValueError(f"HipOscillator.{name} must be > 0, got {getattr(self, name)}")
        for name in ("t_start", "amplitude", "f_start", "f_end", "kp", "kd"):
            if getattr(self, name) < 0:
                raise ValueError(f"HipOscillator.{name} must be >= 0, got {getattr(self, name)}")

    def ramp(self, t: float) -> tuple[float, float]:
        """Ramp level ``r`` in [0, 1] at time ``t`` (s) and its rate ``dr/dt`` (1/s)."""
        s = (t - self.t_start) / self.t_ramp
        if s <= 0.0:
            return 0.0, 0.0
        if s >= 1.0:
            return 1.0, 0.0
        return s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s) / self.t_ramp

    def phase(self, t: float) -> float:
        """Oscillator phase ``phi(t) = 2 pi int f`` (rad), 0 before ``t_start``."""
        tau = t - self.t_start
        if tau <= 0:
            return 0.0
        df = self.f_end - self.f_start
        if tau <= self.t_ramp:
            cycles = self.f_start * tau + df * self.t_ramp * _smoothstep_integral(tau / self.t_ramp)
        else:
            cycles = self.f_start * self.t_ramp + df * self.t_ramp * 0.5
            cycles += self.f_end * (tau - self.t_ramp)
        return 2.0 * math.pi * cycles

    def frequency(self, t: float) -> float:
        """Oscillation frequency ``f(t) = dphi/dt / (2 pi)`` (Hz); 0 before ``t_start``."""
        if t < self.t_start:
            return 0.0
        return self.f_start + (self.f_end - self.f_start) * self.ramp(t)[0]

    def _targets(self, t: float) -> tuple[float, float, float, float]:
        # mean hip angle theta0 and oscillation A sin(phi), with their rates
        r, dr = self.ramp(t)
        doff = self.offset - self.stand_offset
        th0, dth0 = self.stand_offset + doff * r, doff * dr
        phi = self.phase(t)
        w = 2.0 * math.pi * self.frequency(t)
        sp, cp = math.sin(phi), math.cos(phi)
        a, da = self.amplitude * r, self.amplitude * dr
        return th0, dth0, a * sp, da * sp + a * w * cp

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Hip-angle targets and their rates at time ``t``.

        Returns:
            ``(theta_star, dtheta_star)``, each of size `2` (left, right), rad and rad/s.
        """
        th0, dth0, osc, dosc = self._targets(t)
        return np.array([th0 + osc, th0 - osc]), np.array([dth0 + dosc, dth0 - dosc])

    def torques(
        self, t: float, q_left: float, q_right: float, dq_left: float, dq_right: float
    ) -> tuple[float, float]:
        """Scalar fast path of ``__call__`` (plain floats, for the 3240 Hz loop).

        Returns:
            ``(tau_left, tau_right)`` in N m, clipped to ``max_torque``.
        """
        th0, dth0, osc, dosc = self._targets(t)
        tl = self.kp * (th0 + osc - q_left) + self.kd * (dth0 + dosc - dq_left)
        tr = self.kp * (th0 - osc - q_right) + self.kd * (dth0 - dosc - dq_right)
        lim = self.max_torque
        return min(max(tl, -lim), lim), min(max(tr, -lim), lim)

    def __call__(self, t: float, hip_angle: np.ndarray, hip_velocity: np.ndarray) -> np.ndarray:
        """Hip torques (N m) at time ``t``.

        Args:
            t: time since the start of the run (s).
            hip_angle: hip angles relative to the trunk (rad), size `2` (left, right).
            hip_velocity: their rates (rad/s), size `2`.

        Returns:
            Torques, size `2`, clipped to ``[-max_torque, max_torque]``.
        """
        q = np.asarray(hip_angle, dtype=np.float64)
        dq = np.asarray(hip_velocity, dtype=np.float64)
        if q.shape != (2,) or dq.shape != (2,):
            raise ValueError(
                f"hip_angle and hip_velocity must have shape (2,), got {q.shape}, {dq.shape}"
            )
        return np.array(self.torques(t, float(q[0]), float(q[1]), float(dq[0]), float(dq[1])))
