"""A MuJoCo planar 7-segment spring-legged biped (JenaWalker II style) as a Gymnasium env.

The model (``jena_walker.xml``) has a trunk and, per leg, a thigh, a shank and a foot with a
heel and a ball contact sphere. Hips carry torque motors; knees and ankles are passive and
held by mono- and bi-articular tension springs (MuJoCo spatial tendons). The trunk moves in
the sagittal plane (slide x, slide z) and its pitch is held by a stiff torsional spring, like
the boom that carries the real robot.

Observation (math.md Sec. 9), 23-D, metres and m/s, ``y`` is the height above the ground::

    [speed, body_x, body_y,
     left_hip_x, left_hip_y, left_knee_x, left_knee_y, left_ankle_x, left_ankle_y,
     left_heel_x, left_heel_y, left_ball_x, left_ball_y,
     right_hip_x, ..., right_ball_y]

``speed`` is the forward (x) velocity of the body point (the trunk's centre of mass).
Action: the two hip torques (left, right) as fractions of ``BipedParams.max_hip_torque``, in
``[-1, 1]^2`` (a normalised Box, as Gymnasium recommends); positive torque swings the thigh
forward.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from importlib import resources
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike

__all__ = [
    "OBSERVATION_NAMES",
    "POINT_NAMES",
    "TENDON_NAMES",
    "BipedParams",
    "BipedEnv",
    "load_model",
    "standing_state",
]

SIDES = ("left", "right")
#: The tension springs of one leg, in the order of ``BipedParams`` fields.
TENDON_NAMES = ("rf", "ham", "vas", "gas", "sol", "ta")
#: The points of one leg whose (x, y) the observation carries, from the hip down.
POINT_NAMES = ("hip", "knee", "ankle", "heel", "ball")
#: The 23 observation names (math.md Sec. 9): speed, body (x, y), then (x, y) of hip, knee,
#: ankle, heel and ball of the left and then the right leg.
OBSERVATION_NAMES: tuple[str, ...] = (
    "speed",
    "body_x",
    "body_y",
    *(f"{s}_{p}_{c}" for s in SIDES for p in POINT_NAMES for c in ("x", "y")),
)
FOOT_GEOMS = ("left_heel", "left_ball", "right_heel", "right_ball")
# Geoms whose touching the floor counts as a fall.
_FALL_GEOMS = ("trunk", "left_thigh", "left_shank", "right_thigh", "right_shank")


@dataclasses.dataclass(frozen=True)
class BipedParams:
    """Physical and simulation parameters of the biped (defaults: the tuned model).

    Spring ``k`` values are tendon stiffnesses in N/m; ``l0`` values are rest lengths in m
    (a spring is slack below its rest length and pulls with ``k (l - l0)`` above it). In the
    straight, vertical zero pose the tendons are rf 0.3801, ham 0.3801, vas 0.1600, gas
    0.2800, sol 0.1001 and ta 0.1101 m long, and their moment arms are about 30 mm at the hip
    (pulley), 25-27 mm at the knee (pulley) and 30 mm at the ankle. With the defaults, vas
    becomes taut at 0.28 rad of knee flexion, sol above 0.25 rad of plantarflexion, ta
    beyond 0.32 rad of plantarflexion, rf at 0.40 rad of hip extension (straight knee), ham
    at 0.71 rad of hip flexion (straight knee), and gas is taut in the zero pose (slack
    beyond 0.14 rad of knee flexion). The defaults are the tuned model of
    ``docs/walkers/biped.md``.

    Attributes:
        timestep: physics step (s); 1/3240 s gives 54 steps per 60 Hz control step.
        max_hip_torque: hip motor limit (N m); actions in [-1, 1] are scaled by it.
        rf_k, rf_l0: hip-knee front (rectus femoris analogue).
        ham_k, ham_l0: hip-knee back (hamstrings analogue).
        vas_k, vas_l0: knee front (vasti analogue), the knee extensor.
        gas_k, gas_l0: knee-ankle back (gastrocnemius analogue).
        sol_k, sol_l0: ankle back (soleus analogue).
        ta_k, ta_l0: ankle front (tibialis anterior analogue).
        knee_min: the knee's extension stop (rad of flexion; the knee range is [knee_min, 1.7]).
        knee_damping, ankle_damping, hip_damping: joint viscous damping (N m s/rad).
        trunk_pitch_stiffness, trunk_pitch_damping: the boom's torsional spring holding the
            trunk upright (N m/rad, N m s/rad).
        friction: sliding friction coefficient of the feet on the floor.
        stand_hip, stand_knee: the pose (rad) the standing state is settled from, feet flat.
        hold_kp, hold_kd: the hip PD gains (N m/rad, N m s/rad) that hold the hips at
            ``stand_hip`` while the standing state settles.
        settle_time: how long (s) the standing state settles.
        fall_height: the episode terminates when the body point drops below this (m).
        max_pitch: ... or when the trunk pitch exceeds this (rad), or when the trunk, a thigh
            or a shank touches the floor.
    """

    timestep: float = 1.0 / 3240.0
    max_hip_torque: float = 10.0
    rf_k: float = 1000.0
    rf_l0: float = 0.3921
    ham_k: float = 1000.0
    ham_l0: float = 0.4013
    vas_k: float = 3200.0
    vas_l0: float = 0.1669
    gas_k: float = 1000.0
    gas_l0: float = 0.2759
    sol_k: float = 20000.0
    sol_l0: float = 0.0927
    ta_k: float = 8000.0
    ta_l0: float = 0.1190
    knee_min: float = 0.08
    knee_damping: float = 0.027
    ankle_damping: float = 0.027
    hip_damping: float = 0.0
    trunk_pitch_stiffness: float = 100.0
    trunk_pitch_damping: float = 2.0
    friction: float = 1.0
    stand_hip: float = 0.04
    stand_knee: float = 0.08
    hold_kp: float = 56.0
    hold_kd: float = 0.32
    settle_time: float = 1.5
    fall_height: float = 0.25
    max_pitch: float = 0.6

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not np.isfinite(v):
                raise TypeError(f"BipedParams.{f.name} must be a finite number, got {v!r}")
        positive = ("timestep", "max_hip_torque", "friction", "fall_height", "max_pitch")
        for name in positive + tuple(f"{t}_l0" for t in TENDON_NAMES):
            if getattr(self, name) <= 0:
                raise ValueError(f"BipedParams.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.knee_min < 1.7:
            raise ValueError(f"BipedParams.knee_min must be in [0, 1.7), got {self.knee_min}")
        nonneg = (
            *(f"{t}_k" for t in TENDON_NAMES),
            "knee_damping",
            "ankle_damping",
            "hip_damping",
            "trunk_pitch_stiffness",
            "trunk_pitch_damping",
            "settle_time",
            "hold_kp",
            "hold_kd",
        )
        for name in nonneg:
            if getattr(self, name) < 0:
                raise ValueError(f"BipedParams.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def sim_frequency(self) -> float:
        """Physics rate (Hz), ``1 / timestep``."""
        return 1.0 / self.timestep


def _model_path() -> str:
    return str(resources.files("walkers.biped").joinpath("jena_walker.xml"))


def load_model(params: BipedParams | None = None) -> mujoco.MjModel:
    """Compile ``jena_walker.xml`` and write ``params`` into the model.

    Args:
        params: the parameters; ``None`` for the defaults.

    Returns:
        The compiled ``mujoco.MjModel`` with the stiffnesses, rest lengths, damping, trunk
        spring, friction, torque limit and timestep of ``params``.
    """
    p = BipedParams() if params is None else params
    if not isinstance(p, BipedParams):
        raise TypeError(f"params must be a BipedParams, got {type(p).__name__}")
    m = mujoco.MjModel.from_xml_path(_model_path())
    m.opt.timestep = p.timestep
    for s in SIDES:
        # 1. Tension-only springs: rest-length range [0, l0].
        for t in TENDON_NAMES:
            i = m.tendon(f"{s}_{t}").id
            m.tendon_stiffness[i] = getattr(p, f"{t}_k")
            m.tendon_lengthspring[i] = (0.0, getattr(p, f"{t}_l0"))
        # 2. Joint damping of the passive joints (and of the hip, usually 0).
        for j, name in (
            ("knee", "knee_damping"),
            ("ankle", "ankle_damping"),
            ("hip", "hip_damping"),
        ):
            m.dof_damping[m.joint(f"{s}_{j}").dofadr[0]] = getattr(p, name)
        m.jnt_range[m.joint(f"{s}_knee").id, 0] = p.knee_min
        m.geom_friction[m.geom(f"{s}_heel").id, 0] = p.friction
        m.geom_friction[m.geom(f"{s}_ball").id, 0] = p.friction
        m.actuator_ctrlrange[m.actuator(f"{s}_hip").id] = (-p.max_hip_torque, p.max_hip_torque)
    # 3. The boom's pitch spring on the trunk.
    jp = m.joint("root_pitch")
    m.jnt_stiffness[jp.id] = p.trunk_pitch_stiffness
    m.dof_damping[jp.dofadr[0]] = p.trunk_pitch_damping
    return m


def _flat_feet_pose(m: mujoco.MjModel, d: mujoco.MjData, hip: float, knee: float) -> None:
    """Symmetric pose, both feet flat with their contact spheres resting on the floor."""
    mujoco.mj_resetData(m, d)
    for s in SIDES:
        d.qpos[m.joint(f"{s}_hip").qposadr[0]] = hip
        d.qpos[m.joint(f"{s}_knee").qposadr[0]] = knee
        # foot angle = hip - knee + ankle = 0 keeps the sole horizontal
        d.qpos[m.joint(f"{s}_ankle").qposadr[0]] = knee - hip
    mujoco.mj_kinematics(m, d)
    feet = [m.geom(g).id for g in FOOT_GEOMS]
    lowest = np.min(d.geom_xpos[feet, 2] - m.geom_size[feet, 0])
    d.qpos[m.joint("root_z").qposadr[0]] -= lowest
    mujoco.mj_kinematics(m, d)


@functools.lru_cache(maxsize=16)
def _standing_state_cached(params: BipedParams) -> tuple[tuple[float, ...], tuple[float, ...]]:
    m = load_model(params)
    # Heavy extra damping on every degree of freedom lets the biped come to rest quickly;
    # it changes the path to the static equilibrium, not the equilibrium itself.
    m.dof_damping[:] += 2.0
    d = mujoco.MjData(m)
    _flat_feet_pose(m, d, params.stand_hip, params.stand_knee)
    hq = [m.joint(f"{s}_hip").qposadr[0] for s in SIDES]
    hv = [m.joint(f"{s}_hip").dofadr[0] for s in SIDES]
    lim = params.max_hip_torque
    # Let the springs and the floor find their equilibrium while a hip PD holds the hips.
    for _ in range(int(round(params.settle_time / params.timestep))):
        tau = params.hold_kp * (params.stand_hip - d.qpos[hq]) - params.hold_kd * d.qvel[hv]
        d.ctrl[:] = np.clip(tau, -lim, lim)
        mujoco.mj_step(m, d)
    qpos = d.qpos.copy()
    qpos[m.joint("root_x").qposadr[0]] = 0.0
    return tuple(qpos.tolist()), tuple(d.qvel.tolist())


def standing_state(params: BipedParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The settled standing state (cached per parameter set).

    Starting from ``(stand_hip, stand_knee)`` with flat feet, the model is simulated for
    ``settle_time`` seconds, with 2 N s/m (N m s/rad) of extra damping on every degree of
    freedom, while a hip PD (``hold_kp``, ``hold_kd``) holds both hips at ``stand_hip``;
    knees and ankles settle on their springs into the static equilibrium. The trunk is then
    moved back to ``x = 0``.

    Args:
        params: the parameters; ``None`` for the defaults.

    Returns:
        ``(qpos, qvel)``, arrays of size `nq` and `nv` (9 each).
    """
    p = BipedParams() if params is None else params
    qpos, qvel = _standing_state_cached(p)
    return np.array(qpos), np.array(qvel)


class BipedEnv(gymnasium.Env):
    """Gymnasium environment of the spring-legged biped.

    Each ``step`` holds the hip torques ``action * max_hip_torque`` for
    ``sim_frequency / control_frequency`` physics steps (zero-order hold). The default
    control rate is 60 Hz on a 3240 Hz simulation (54 physics steps per control step);
    ``control_frequency`` must divide the simulation rate.

    Reward: the mean forward speed of the body over the control step (m/s). Episodes
    terminate on a fall (body below ``fall_height``, ``|pitch| > max_pitch``, trunk, thigh or
    shank on the floor, or a non-finite state) and are truncated after ``max_duration``
    seconds when that is given.

    ``info`` holds ``time`` (s), ``contacts`` (4 bools: left heel, left ball, right heel,
    right ball touching the floor in the current state), ``flight`` (no foot contact now),
    ``flight_fraction`` (share of the step's physics steps that started in flight),
    ``hip_angle`` and ``hip_velocity`` (rad, rad/s, left and right, relative to the trunk),
    ``torque`` (N m), ``pitch`` (rad) and ``fell``.

    Args:
        params: physical parameters (``BipedParams()`` when ``None``).
        control_frequency: control rate (Hz), default 60.
        max_duration: truncate episodes after this many seconds (``None``: never).
        reset_noise: half-width of the uniform noise (rad) added to the hip, knee and ankle
            angles of the standing state at reset (default 0).
        render_mode: ``None`` or ``"rgb_array"`` (MuJoCo offscreen rendering; headless needs
            ``MUJOCO_GL=egl`` or ``osmesa``).
        width: width of rendered frames (pixels).
        height: height of rendered frames (pixels).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        params: BipedParams | None = None,
        control_frequency: float = 60.0,
        max_duration: float | None = None,
        reset_noise: float = 0.0,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
    ) -> None:
        super().__init__()
        self.params = BipedParams() if params is None else params
        if not isinstance(self.params, BipedParams):
            raise TypeError(f"params must be a BipedParams, got {type(self.params).__name__}")
        if not np.isfinite(control_frequency) or control_frequency <= 0:
            raise ValueError(f"control_frequency must be > 0, got {control_frequency}")
        ratio = self.params.sim_frequency / control_frequency
        self.frame_skip = int(round(ratio))
        if self.frame_skip < 1 or abs(ratio - self.frame_skip) > 1e-6 * ratio:
            raise ValueError(
                f"control_frequency {control_frequency} Hz must divide the simulation rate "
                f"{self.params.sim_frequency:g} Hz (e.g. 30, 60, 120, 3240 for the default "
                f"timestep 1/3240 s)"
            )
        if max_duration is not None and not max_duration > 0:
            raise ValueError(f"max_duration must be > 0 or None, got {max_duration}")
        if not np.isfinite(reset_noise) or reset_noise < 0:
            raise ValueError(f"reset_noise must be >= 0, got {reset_noise}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.control_frequency = float(control_frequency)
        self.dt = self.frame_skip * self.params.timestep
        self.max_duration = max_duration
        self.reset_noise = float(reset_noise)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.control_frequency}
        self._width, self._height = int(width), int(height)
        self._renderer: mujoco.Renderer | None = None

        # 1. Model, data and the sensordata indices: body velocity (speed is its x), the
        #    positions (x, z) of the 11 points, contact counts of the four foot spheres and
        #    of the geoms whose floor contact means a fall.
        self.model = load_model(self.params)
        self.data = mujoco.MjData(self.model)
        m = self.model
        points = ("body",) + tuple(f"{s}_{p}" for s in SIDES for p in POINT_NAMES)
        pos = [m.sensor(f"{n}_pos").adr[0] for n in points]
        self._sd_obs = np.array(
            [m.sensor("body_vel").adr[0]] + [a + c for a in pos for c in (0, 2)]
        )
        # the contact sensors are contiguous: slices are cheaper than index arrays
        foot = [int(m.sensor(f"{g}_contact").adr[0]) for g in FOOT_GEOMS]
        fall = [int(m.sensor(f"{g}_contact").adr[0]) for g in _FALL_GEOMS]
        if foot + fall != list(range(foot[0], foot[0] + 9)):
            raise RuntimeError("jena_walker.xml: contact sensors must be contiguous, feet first")
        self._sd_contacts = slice(foot[0], foot[0] + 4)
        self._sd_fall = slice(foot[0] + 4, foot[0] + 9)
        self._sensordata = self.data.sensordata  # a view into MjData, valid for its lifetime
        self._qpitch = m.joint("root_pitch").qposadr[0]
        self._hip_q = np.array([m.joint(f"{s}_hip").qposadr[0] for s in SIDES])
        self._hip_v = np.array([m.joint(f"{s}_hip").dofadr[0] for s in SIDES])
        self._leg_q = np.array(
            [m.joint(f"{s}_{j}").qposadr[0] for s in SIDES for j in ("hip", "knee", "ankle")]
        )
        self._stand_qpos, self._stand_qvel = standing_state(self.params)

        # 2. Spaces: finite bounds (x grows with the distance run, so it gets a wide range).
        low = np.full(23, -1.0e6)
        high = np.full(23, 1.0e6)
        low[0], high[0] = -100.0, 100.0
        low[2::2], high[2::2] = -10.0, 10.0
        self._obs_low, self._obs_high = low, high
        self.observation_space = spaces.Box(low, high, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self._contacts = np.zeros(4, dtype=bool)
        self._fell = False

    # ----------------------------------------------------------------------------------
    # physics-level access (walkers.biped.data records at the simulation rate with these)
    # ----------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time since the last reset (s)."""
        return float(self.data.time)

    def hip_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Hip angles and velocities relative to the trunk, each of size `2` (left, right)."""
        return self.data.qpos[self._hip_q].copy(), self.data.qvel[self._hip_v].copy()

    def physics_step(self, torque: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Advance one physics step with the hip torques ``torque`` (N m, clipped).

        MuJoCo evaluates sensors and collisions before it integrates, so this returns the
        observation and the contacts of the state the step *started* from, at no extra cost
        (what a recording at the simulation rate needs).

        Args:
            torque: hip torques (left, right) in N m, size `2`.

        Returns:
            ``(obs, contacts)`` of the pre-step state: the 23-D observation and the foot
            contact flags (left heel, left ball, right heel, right ball), size `4`.
        """
        d = self.data
        lim = self.params.max_hip_torque
        tau = np.asarray(torque, dtype=np.float64)
        d.ctrl[0] = min(max(float(tau[0]), -lim), lim)
        d.ctrl[1] = min(max(float(tau[1]), -lim), lim)
        mujoco.mj_step(self.model, d)
        return self._read_sensors()

    def _read_sensors(self) -> tuple[np.ndarray, np.ndarray]:
        sd = self._sensordata
        c = sd[self._sd_contacts] > 0  # a new array each call: safe to hand out
        self._contacts = c
        if not self._fell and sd[self._sd_fall].max() > 0:
            self._fell = True
        return sd[self._sd_obs], c

    def observe(self) -> np.ndarray:
        """The 23-D observation of the current state (``OBSERVATION_NAMES``), float64.

        Runs ``mujoco.mj_forward`` (which also refreshes the contact flags).
        """
        mujoco.mj_forward(self.model, self.data)
        return self._read_sensors()[0]

    def contacts(self) -> np.ndarray:
        """Foot contact flags (size `4`) of the last ``observe`` or ``physics_step``."""
        return self._contacts.copy()

    def fallen(self, obs: np.ndarray) -> bool:
        """Whether the biped has fallen, given the observation ``obs`` of the current state.

        True after the trunk, a thigh or a shank touched the floor (since the last reset),
        or when the body is below ``fall_height``, ``|pitch| > max_pitch`` or the state is
        not finite.
        """
        p = self.params
        # written so that NaN counts as a fall (comparisons with NaN are False)
        return bool(
            self._fell
            or not obs[2] >= p.fall_height
            or not abs(self.data.qpos[self._qpitch]) <= p.max_pitch
            or not math.isfinite(obs[0] + obs[1])
        )

    # ----------------------------------------------------------------------------------
    # Gymnasium API
    # ----------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start from the settled standing state.

        Args:
            seed: seeds ``self.np_random`` (reset noise).
            options: optional ``"qpos"`` (size 9) and ``"qvel"`` (size 9) to start from an
                exact state, and ``"noise"`` to override ``reset_noise`` for this reset.

        Returns:
            ``(observation, info)``.
        """
        super().reset(seed=seed)
        options = {} if options is None else dict(options)
        unknown = set(options) - {"qpos", "qvel", "noise"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; use qpos, qvel, noise")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        qpos = self._stand_qpos.copy()
        qvel = self._stand_qvel.copy()
        if "qpos" in options:
            qpos = self._state_option(options["qpos"], m.nq, "qpos")
        if "qvel" in options:
            qvel = self._state_option(options["qvel"], m.nv, "qvel")
        noise = float(options.get("noise", self.reset_noise))
        if not np.isfinite(noise) or noise < 0:
            raise ValueError(f"reset noise must be >= 0, got {noise}")
        if noise > 0:
            qpos[self._leg_q] += self.np_random.uniform(-noise, noise, size=self._leg_q.size)
        d.qpos[:] = qpos
        d.qvel[:] = qvel
        self._fell = False
        obs = self.observe()
        return obs, self._info(obs, flight_fraction=float(not self._contacts.any()))

    @staticmethod
    def _state_option(value: Any, size: int, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (size,):
            raise ValueError(f"options['{name}'] must have shape ({size},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"options['{name}'] must be finite")
        return arr.copy()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply the hip torques ``action * max_hip_torque`` for one control period.

        Args:
            action: size `2`, in ``[-1, 1]`` (values outside are clipped; NaN raises).

        Returns:
            ``(observation, reward, terminated, truncated, info)``.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (2,):
            raise ValueError(f"action must have shape (2,), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a}")
        torque = np.clip(a, -1.0, 1.0) * self.params.max_hip_torque
        # 1. Zero-order hold over frame_skip physics steps, counting steps in flight.
        x0 = float(self.data.sensordata[self._sd_obs[1]])
        n_flight = 0
        for _ in range(self.frame_skip):
            _, c = self.physics_step(torque)
            n_flight += not c.any()
            if self._fell:
                break
        # 2. Observation, reward (mean speed over the step), termination.
        obs = self.observe()
        reward = float((obs[1] - x0) / self.dt)
        terminated = self.fallen(obs)
        truncated = bool(
            self.max_duration is not None and self.data.time >= self.max_duration - 1e-12
        )
        obs = np.nan_to_num(np.clip(obs, self._obs_low, self._obs_high))
        if not np.isfinite(reward):
            reward = 0.0
        info = self._info(obs, flight_fraction=n_flight / self.frame_skip)
        return obs, reward, terminated, truncated, info

    def _info(self, obs: np.ndarray, flight_fraction: float) -> dict[str, Any]:
        hip_angle, hip_velocity = self.hip_state()
        return {
            "time": self.time,
            "contacts": self._contacts.copy(),
            "flight": bool(not self._contacts.any()),
            "flight_fraction": float(flight_fraction),
            "hip_angle": hip_angle,
            "hip_velocity": hip_velocity,
            "torque": self.data.ctrl.copy(),
            "pitch": float(self.data.qpos[self._qpitch]),
            "fell": self.fallen(obs),
        }

    def render(self) -> np.ndarray | None:
        """An RGB frame (`height x width x 3`, uint8) from the tracking side camera."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self._height, self._width)
        self._renderer.update_scene(self.data, camera="side")
        return self._renderer.render().copy()

    def close(self) -> None:
        """Release the offscreen renderer (safe to call twice)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
