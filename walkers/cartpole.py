"""Cart-pole swing-up with the classic PILCO settings, as a Gymnasium environment.

A cart of mass ``M`` on a rail carries a pole, a uniform rod of mass ``m`` and
length ``l`` hinged at the cart. The force ``f`` on the cart is bounded to
``[-f_max, f_max]`` and held constant over each control interval ``dt``
(zero-order hold); the cart feels viscous friction ``-b dx``.

The action is the normalised force ``a = f / f_max`` in ``[-1, 1]`` (Gymnasium
recommends normalised action boxes; its checker warns otherwise); actions
outside are clipped, so ``|f| <= f_max`` always.

State (PILCO's order): ``s = [x, dx, dtheta, theta]`` with the cart position
``x`` (m), its velocity, the pole's angular velocity and the pole angle
``theta`` (rad), **zero when hanging down** and ``pi`` when upright. The angle is
not wrapped. The pole's tip is at ``(x + l sin theta, -l cos theta)``.

Equations of motion (Lagrangian of cart and rod, rod inertia ``m l^2 / 12``
about its centre)::

    (M + m) xdd + (m l / 2) cos(theta) thdd - (m l / 2) sin(theta) dth^2 = f - b dx
    (m l^2 / 3) thdd + (m l / 2) cos(theta) xdd + (m g l / 2) sin(theta) = 0

solved for the accelerations::

    xdd  = (4 f - 4 b dx + 2 m l dth^2 sin th + 3 m g sin th cos th) / (4 (M + m) - 3 m cos^2 th)
    thdd = -3 (xdd cos th + g sin th) / (2 l)

Defaults: ``M = m = 0.5`` kg, ``l = 0.5`` m, ``b = 0.1`` N s/m, ``g = 9.82``
m/s^2, ``f_max = 10`` N, ``dt = 0.1`` s, episodes of 4 s (40 steps), initial
state ``N(0, 0.1^2 I)`` (hanging down, at rest), measurement noise of standard
deviation 0.01 on every observed coordinate.

The observation is the noisy state; :attr:`CartPoleSwingUpEnv.state` is the
true one. The reward is minus PILCO's saturating cost of the tip's distance
``d`` to the upright position above the origin,
``-(1 - exp(-d^2 / (2 * 0.25^2)))``, of the true state after the step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from scipy.integrate import solve_ivp

__all__ = ["ENV_ID", "CartPoleSwingUpEnv", "cartpole_derivatives", "register", "tip_distance"]

#: bound of every observed coordinate in the observation space
OBSERVATION_BOUND = 1e4


def cartpole_derivatives(
    state: np.ndarray,
    force: float,
    cart_mass: float = 0.5,
    pole_mass: float = 0.5,
    pole_length: float = 0.5,
    friction: float = 0.1,
    gravity: float = 9.82,
) -> np.ndarray:
    """Time derivative of the cart-pole state.

    Args:
        state: `4` state ``[x, dx, dtheta, theta]`` (theta = 0 hanging down).
        force: the force on the cart (N), already bounded.
        cart_mass, pole_mass, pole_length, friction, gravity: the physical constants.

    Returns:
        `4` array ``[dx, xdd, thdd, dtheta]``.
    """
    _, dx, dth, th = state
    M, m, l, b, g = cart_mass, pole_mass, pole_length, friction, gravity
    s, c = np.sin(th), np.cos(th)
    xdd = (4 * force - 4 * b * dx + 2 * m * l * dth**2 * s + 3 * m * g * s * c) / (
        4 * (M + m) - 3 * m * c**2
    )
    thdd = -3 * (xdd * c + g * s) / (2 * l)
    return np.array([dx, xdd, thdd, dth])


def tip_distance(state: np.ndarray, pole_length: float = 0.5) -> np.ndarray:
    """Distance of the pole's tip from the upright position above the origin.

    Args:
        state: `... x 4` states ``[x, dx, dtheta, theta]``.
        pole_length: ``l``.

    Returns:
        `...` distances ``sqrt((x + l sin th)^2 + (l cos th + l)^2)``.
    """
    state = np.asarray(state)
    x, th = state[..., 0], state[..., 3]
    return np.hypot(x + pole_length * np.sin(th), pole_length * np.cos(th) + pole_length)


class CartPoleSwingUpEnv(gym.Env):
    """Cart-pole swing-up (PILCO's benchmark) with noisy state observations.

    Args:
        cart_mass: ``M`` (kg).
        pole_mass: ``m`` (kg).
        pole_length: ``l`` (m).
        friction: cart friction coefficient ``b`` (N s/m).
        gravity: ``g`` (m/s^2).
        max_force: force bound ``f_max`` (N): the action ``a`` in ``[-1, 1]`` applies
            ``f = f_max a`` (clipped).
        dt: control interval (s), the force is held over it.
        episode_seconds: length of an episode; ``truncated`` is set after
            ``round(episode_seconds / dt)`` steps. ``None``: never truncated.
        initial_state_mean: `4` mean of the initial state (default hanging, at rest).
        initial_state_std: standard deviation of each initial coordinate.
        observation_noise_std: standard deviation of the measurement noise.
        cost_width: width ``sigma_c`` of the saturating cost used as reward.
        rtol, atol: tolerances of ``solve_ivp`` (RK45).
        render_mode: not supported (``None`` only).
    """

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(
        self,
        cart_mass: float = 0.5,
        pole_mass: float = 0.5,
        pole_length: float = 0.5,
        friction: float = 0.1,
        gravity: float = 9.82,
        max_force: float = 10.0,
        dt: float = 0.1,
        episode_seconds: float | None = 4.0,
        initial_state_mean: np.ndarray | None = None,
        initial_state_std: float = 0.1,
        observation_noise_std: float = 0.01,
        cost_width: float = 0.25,
        rtol: float = 1e-9,
        atol: float = 1e-9,
        render_mode: str | None = None,
    ) -> None:
        super().__init__()
        for name, value in (
            ("cart_mass", cart_mass),
            ("pole_mass", pole_mass),
            ("pole_length", pole_length),
            ("gravity", gravity),
            ("max_force", max_force),
            ("dt", dt),
            ("cost_width", cost_width),
        ):
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be positive and finite, got {value}")
        for name, value in (
            ("friction", friction),
            ("initial_state_std", initial_state_std),
            ("observation_noise_std", observation_noise_std),
        ):
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be non-negative and finite, got {value}")
        if episode_seconds is not None and episode_seconds <= 0:
            raise ValueError(f"episode_seconds must be positive or None, got {episode_seconds}")
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (only None)")
        self.cart_mass = float(cart_mass)
        self.pole_mass = float(pole_mass)
        self.pole_length = float(pole_length)
        self.friction = float(friction)
        self.gravity = float(gravity)
        self.max_force = float(max_force)
        self.dt = float(dt)
        self.max_episode_steps = (
            None if episode_seconds is None else int(round(episode_seconds / dt))
        )
        mean = np.zeros(4) if initial_state_mean is None else np.asarray(initial_state_mean, float)
        if mean.shape != (4,):
            raise ValueError(f"initial_state_mean must have shape (4,), got {mean.shape}")
        self.initial_state_mean = mean
        self.initial_state_std = float(initial_state_std)
        self.observation_noise_std = float(observation_noise_std)
        self.cost_width = float(cost_width)
        self.rtol, self.atol = rtol, atol
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float64)
        # finite bounds (the checker warns on infinite ones), far beyond what the
        # bounded force and friction allow in any episode of reasonable length
        bound = np.full(4, OBSERVATION_BOUND)
        self.observation_space = spaces.Box(-bound, bound, dtype=np.float64)
        self.state = mean.copy()
        self._steps = 0

    # -- dynamics -------------------------------------------------------------------------
    def derivatives(self, state: np.ndarray, force: float) -> np.ndarray:
        """``ds/dt`` at ``state`` under ``force`` (see :func:`cartpole_derivatives`)."""
        return cartpole_derivatives(
            state,
            force,
            self.cart_mass,
            self.pole_mass,
            self.pole_length,
            self.friction,
            self.gravity,
        )

    def energy(self, state: np.ndarray) -> float:
        """Mechanical energy (J) of a state: kinetic energy of cart and rod plus gravity."""
        _, dx, dth, th = state
        M, m, l = self.cart_mass, self.pole_mass, self.pole_length
        kinetic = (
            0.5 * (M + m) * dx**2 + 0.5 * m * l * np.cos(th) * dx * dth + m * l**2 * dth**2 / 6
        )
        return float(kinetic - 0.5 * m * self.gravity * l * np.cos(th))

    def cost(self, state: np.ndarray) -> np.ndarray:
        """PILCO's saturating cost ``1 - exp(-d^2 / (2 sigma_c^2))`` of `... x 4` states."""
        d = tip_distance(state, self.pole_length)
        return 1.0 - np.exp(-0.5 * d**2 / self.cost_width**2)

    def _observe(self) -> np.ndarray:
        noise = self.np_random.normal(0.0, self.observation_noise_std, size=4)
        return (self.state + noise).astype(np.float64)

    # -- Gymnasium API ----------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start hanging down: ``s_0 ~ N(initial_state_mean, initial_state_std^2 I)``.

        ``options={"state": s}`` starts from the exact state ``s`` (`4`) instead.
        """
        super().reset(seed=seed)
        if options is not None and "state" in options:
            state = np.asarray(options["state"], dtype=np.float64)
            if state.shape != (4,) or not np.isfinite(state).all():
                raise ValueError(f"options['state'] must be 4 finite numbers, got {state}")
            self.state = state.copy()
        else:
            self.state = self.initial_state_mean + self.initial_state_std * self.np_random.normal(
                size=4
            )
        self._steps = 0
        return self._observe(), {"state": self.state.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold the force ``f_max clip(a, -1, 1)`` for ``dt`` seconds, observe the noisy state."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (1,) or not np.isfinite(a).all():
            raise ValueError(f"action must be one finite number, got {action!r}")
        force = self.max_force * float(np.clip(a[0], -1.0, 1.0))
        sol = solve_ivp(
            lambda _t, s: self.derivatives(s, force),
            (0.0, self.dt),
            self.state,
            method="RK45",
            rtol=self.rtol,
            atol=self.atol,
        )
        if not sol.success:
            raise RuntimeError(f"cart-pole integration failed: {sol.message}")
        self.state = sol.y[:, -1].copy()
        self._steps += 1
        reward = -float(self.cost(self.state))
        truncated = self.max_episode_steps is not None and self._steps >= self.max_episode_steps
        info = {"state": self.state.copy(), "force": force}
        return self._observe(), reward, False, truncated, info


#: Gymnasium id of the environment (``gymnasium.make(ENV_ID)``)
ENV_ID = "walkers/CartPoleSwingUp-v0"


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (idempotent; done on import)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=CartPoleSwingUpEnv)  # type: ignore[arg-type]


register()
