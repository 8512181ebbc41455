"""Pictures and Rerun recordings of the compass gait walker.

The left leg is drawn in blue and the right leg in red, as in the paper's Fig. 4.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from walkers.compass_gait import (
    CompassGaitParams,
    hip_kinematics,
    walker_geometry,
)

__all__ = ["CompassGaitRenderer", "log_compass_gait_rollout", "render_compass_gait", "render_strip"]

LEFT_COLOR = (0.12, 0.35, 0.85)
RIGHT_COLOR = (0.85, 0.15, 0.12)
GROUND_COLOR = (0.55, 0.45, 0.33)
_RGB8 = {
    "left": [31, 89, 217],
    "right": [217, 38, 31],
    "ground": [140, 115, 84],
    "hip": [20, 20, 20],
}


class CompassGaitRenderer:
    """Reusable matplotlib (Agg, no pyplot) drawing of the walker; one figure per instance.

    Args:
        params: walker parameters (slope and leg length).
        width: image width in pixels.
        height: image height in pixels.
        view_width: width of the view in metres; the view follows the hip.
    """

    def __init__(
        self,
        params: CompassGaitParams,
        width: int = 480,
        height: int = 360,
        view_width: float = 3.0,
    ) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        if width < 16 or height < 16:
            raise ValueError(f"render size must be at least 16 x 16 pixels, got {width} x {height}")
        self.params = params
        self.width, self.height = int(width), int(height)
        self.view_width = float(view_width)
        dpi = 100
        self._fig = Figure(figsize=(self.width / dpi, self.height / dpi), dpi=dpi)
        self._canvas = FigureCanvasAgg(self._fig)
        ax = self._fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        ax.set_aspect("equal")
        self._ax = ax
        lw = max(1.5, 0.012 * self.height)
        (self._ground,) = ax.fill([0, 0, 0], [0, 0, 0], color=GROUND_COLOR, alpha=0.35, lw=0)
        (self._slope,) = ax.plot([], [], color=GROUND_COLOR, lw=lw)
        (self._left,) = ax.plot([], [], color=LEFT_COLOR, lw=2 * lw, solid_capstyle="round")
        (self._right,) = ax.plot([], [], color=RIGHT_COLOR, lw=2 * lw, solid_capstyle="round")
        (self._masses,) = ax.plot([], [], "o", color="0.15", ms=2.2 * lw)
        (self._hip,) = ax.plot([], [], "o", color="0.1", ms=4 * lw)
        self._text = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=9)

    def draw(
        self,
        state: Any,
        stance: str,
        stance_foot_s: float = 0.0,
        *,
        time: float | None = None,
        steps: int | None = None,
        center: float | None = None,
    ) -> np.ndarray:
        """Draw one frame.

        Args:
            state: `4` stance/swing state ``[th_st, th_sw, dth_st, dth_sw]``.
            stance: ``"left"`` or ``"right"``.
            stance_foot_s: stance foot position along the slope (m).
            time: optional time shown in the corner (s).
            steps: optional number of steps shown in the corner.
            center: horizontal centre of the view (m); default the hip.

        Returns:
            `height x width x 3` uint8 RGB image.
        """
        p = self.params
        geo = walker_geometry(np.asarray(state, dtype=np.float64), stance, stance_foot_s, p)
        hip, lf, rf = geo["hip"], geo["left_foot"], geo["right_foot"]
        # 1. View window following the hip, slope through the origin, ground below it.
        cx = float(hip[0]) if center is None else float(center)
        half_w = 0.5 * self.view_width
        half_h = half_w * self.height / self.width
        cy = -cx * math.tan(p.gamma) + 0.55 * p.l
        x0, x1 = cx - half_w, cx + half_w
        y0, y1 = -x0 * math.tan(p.gamma), -x1 * math.tan(p.gamma)
        self._ax.set_xlim(x0, x1)
        self._ax.set_ylim(cy - half_h, cy + half_h)
        bottom = cy - 2 * half_h
        self._ground.set_xy(np.array([[x0, y0], [x1, y1], [x1, bottom], [x0, bottom]]))
        self._slope.set_data([x0, x1], [y0, y1])
        # 2. Legs (left blue, right red), leg masses at distance b from the hip, hip mass.
        self._left.set_data([hip[0], lf[0]], [hip[1], lf[1]])
        self._right.set_data([hip[0], rf[0]], [hip[1], rf[1]])
        frac = p.b / p.l
        ml, mr = hip + frac * (lf - hip), hip + frac * (rf - hip)
        self._masses.set_data([ml[0], mr[0]], [ml[1], mr[1]])
        self._hip.set_data([hip[0]], [hip[1]])
        label = []
        if time is not None:
            label.append(f"t = {time:.2f} s")
        if steps is not None:
            label.append(f"steps = {steps}")
        self._text.set_text("   ".join(label))
        # 3. Rasterise.
        self._canvas.draw()
        return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Drop the figure."""
        self._fig.clear()


def render_compass_gait(
    state: Any,
    stance: str = "left",
    stance_foot_s: float = 0.0,
    params: CompassGaitParams | None = None,
    *,
    coordinates: str = "stance_swing",
    width: int = 480,
    height: int = 360,
    **kwargs: Any,
) -> np.ndarray:
    """Draw one frame of the walker (creates a throw-away :class:`CompassGaitRenderer`).

    Args:
        state: `4` state in ``coordinates`` (``"stance_swing"`` or ``"left_right"``).
        stance: the stance leg.
        stance_foot_s: stance foot position along the slope (m).
        params: walker parameters (default :class:`CompassGaitParams`).
        coordinates: coordinates of ``state``.
        width: image width in pixels.
        height: image height in pixels.
        **kwargs: passed to :meth:`CompassGaitRenderer.draw` (``time``, ``steps``, ``center``).

    Returns:
        `height x width x 3` uint8 RGB image.
    """
    params = CompassGaitParams() if params is None else params
    y = _to_stance_swing(np.asarray(state, dtype=np.float64), np.asarray(stance), coordinates)
    renderer = CompassGaitRenderer(params, width, height)
    try:
        return renderer.draw(y, stance, stance_foot_s, **kwargs)
    finally:
        renderer.close()


def render_strip(
    rollout: dict[str, np.ndarray],
    params: CompassGaitParams,
    indices: Any,
    *,
    width: int = 320,
    height: int = 240,
) -> np.ndarray:
    """Frames of a rollout (from :func:`walkers.compass_gait.collect_rollout`) side by side.

    Args:
        rollout: dict with ``states_stance_swing`` `T x 4`, ``stance`` `T`, ``stance_foot_s``
            `T`, ``times`` `T` and ``steps`` `T`.
        params: walker parameters.
        indices: `K` time indices to draw.
        width: width of each frame in pixels.
        height: height of each frame in pixels.

    Returns:
        `height x (K * width) x 3` uint8 RGB image.
    """
    renderer = CompassGaitRenderer(params, width, height)
    try:
        frames = [
            renderer.draw(
                rollout["states_stance_swing"][k],
                str(rollout["stance"][k]),
                float(rollout["stance_foot_s"][k]),
                time=float(rollout["times"][k]),
                steps=int(rollout["steps"][k]),
            )
            for k in np.asarray(indices, dtype=int)
        ]
    finally:
        renderer.close()
    return np.concatenate(frames, axis=1)


def _to_stance_swing(states: np.ndarray, stance: np.ndarray, coordinates: str) -> np.ndarray:
    if coordinates == "stance_swing":
        return states
    if coordinates != "left_right":
        raise ValueError(f"coordinates must be 'left_right' or 'stance_swing', got {coordinates!r}")
    right = (stance == "right")[..., None]
    return np.where(right, states[..., [1, 0, 3, 2]], states)


def _reconstruct_stance_foot(
    states_ss: np.ndarray, stance: np.ndarray, times: np.ndarray, params: CompassGaitParams
) -> np.ndarray:
    """Approximate stance-foot positions along the slope from the stance switches alone.

    The hip moves continuously through a heel strike, so across a switch between samples
    ``k-1`` and ``k`` its along-slope position is advanced by the trapezoidal rule on its
    velocity and the new stance foot is placed a leg below it; the error is of the order of
    ``dt`` times the jump of the hip velocity at the strike (millimetres at ``dt = 0.05`` s).
    """
    g, l = params.gamma, params.l
    s = np.zeros(len(states_ss))
    for k in range(1, len(states_ss)):
        s[k] = s[k - 1]
        if stance[k] != stance[k - 1]:
            (a0, _, w0, _), (a1, _, w1, _) = states_ss[k - 1], states_ss[k]
            hip_prev = s[k - 1] + l * math.sin(a0 - g)
            v_prev, v_next = l * w0 * math.cos(a0 - g), l * w1 * math.cos(a1 - g)
            hip_next = hip_prev + 0.5 * (times[k] - times[k - 1]) * (v_prev + v_next)
            s[k] = hip_next - l * math.sin(a1 - g)
    return s


def log_compass_gait_rollout(
    recording_or_path: Any,
    states: Any,
    stance: Any,
    times: Any,
    *,
    params: CompassGaitParams | None = None,
    coordinates: str = "left_right",
    stance_foot_s: Any = None,
    actions: Any = None,
    entity: str = "compass_gait",
    application_id: str = "torchpilco_compass_gait",
) -> Any:
    """Log a rollout's geometry and scalars to a Rerun recording.

    Entities (Rerun's 2D views draw ``+y`` downwards, so heights are logged negated: the
    picture is upright): ``{entity}/world/slope`` (static line strip), ``{entity}/world/left_leg``
    (blue) and ``{entity}/world/right_leg`` (red) line strips from the hip to each foot,
    ``{entity}/world/hip`` point; scalars ``{entity}/state/<name>`` for the four state entries,
    ``{entity}/hip/height`` (above the slope), ``{entity}/hip/speed`` (along the slope),
    ``{entity}/stance_left`` (1 while the left leg is in stance) and ``{entity}/torque`` (when
    ``actions`` is given). Timelines ``time`` (duration, s) and ``step`` (sample index).

    Args:
        recording_or_path: a ``rr.RecordingStream`` to log into, or a path of a ``.rrd`` file
            to write (a new recording, flushed and closed before returning).
        states: `T x 4` states in ``coordinates``.
        stance: `T` stance legs (``"left"``/``"right"``), or one string for all samples.
        times: `T` sample times (s).
        params: walker parameters (default :class:`CompassGaitParams`).
        coordinates: ``"left_right"`` or ``"stance_swing"``.
        stance_foot_s: `T` stance foot positions along the slope (``info["stance_foot_s"]``);
            None reconstructs them approximately from the stance switches.
        actions: optional `T` or `T x 1` (or `T-1`) torques; ``actions[k]`` is logged at
            sample ``k``.
        entity: root entity path.
        application_id: application id of a new recording.

    Returns:
        The ``rr.RecordingStream`` that was logged to.
    """
    import rerun as rr

    params = CompassGaitParams() if params is None else params
    # 1. Check and convert the inputs.
    x = np.asarray(states, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 4 or len(x) == 0:
        raise ValueError(f"states must be T x 4 with T >= 1, got shape {x.shape}")
    n = len(x)
    st = np.asarray(stance)
    st = np.full(n, str(st)) if st.ndim == 0 else st.astype(str)
    if st.shape != (n,) or not np.all(np.isin(st, ["left", "right"])):
        raise ValueError("stance must be 'left'/'right' or T of them")
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (n,) or not np.all(np.isfinite(t)):
        raise ValueError(f"times must be T = {n} finite numbers, got shape {t.shape}")
    y = _to_stance_swing(x, st, coordinates)
    if stance_foot_s is None:
        s = _reconstruct_stance_foot(y, st, t, params)
    else:
        s = np.asarray(stance_foot_s, dtype=np.float64)
        if s.shape != (n,):
            raise ValueError(f"stance_foot_s must have shape ({n},), got {s.shape}")
    u = None
    if actions is not None:
        u = np.asarray(actions, dtype=np.float64).reshape(-1)
        if len(u) not in (n, n - 1):
            raise ValueError(f"actions must have T or T-1 entries, got {len(u)} for T = {n}")

    # 2. Recording: reuse a stream or write a new file.
    own = not isinstance(recording_or_path, rr.RecordingStream)
    if own:
        path = Path(recording_or_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream(application_id)
        rec.save(path)
    else:
        rec = recording_or_path

    geo = walker_geometry(y, st, s, params)
    hip, lf, rf = geo["hip"], geo["left_foot"], geo["right_foot"]
    kin = hip_kinematics(y, params)
    flip = np.array([1.0, -1.0])
    names = (
        ("q_l", "q_r", "dq_l", "dq_r")
        if coordinates == "left_right"
        else ("th_st", "th_sw", "dth_st", "dth_sw")
    )
    # 3. The slope (static), long enough for the whole rollout.
    lo = float(min(hip[:, 0].min(), s.min())) - 2.0 * params.l
    hi = float(max(hip[:, 0].max(), s.max())) + 2.0 * params.l
    slope = np.array([[lo, -lo * math.tan(params.gamma)], [hi, -hi * math.tan(params.gamma)]])
    rec.log(
        f"{entity}/world/slope",
        rr.LineStrips2D([slope * flip], colors=[_RGB8["ground"]], radii=[0.01]),
        static=True,
    )
    # 4. One frame per sample.
    for k in range(n):
        rec.set_time("step", sequence=k)
        rec.set_time("time", duration=float(t[k]))
        rec.log(
            f"{entity}/world/left_leg",
            rr.LineStrips2D(
                [np.stack([hip[k], lf[k]]) * flip], colors=[_RGB8["left"]], radii=[0.02]
            ),
        )
        rec.log(
            f"{entity}/world/right_leg",
            rr.LineStrips2D(
                [np.stack([hip[k], rf[k]]) * flip], colors=[_RGB8["right"]], radii=[0.02]
            ),
        )
        rec.log(
            f"{entity}/world/hip", rr.Points2D([hip[k] * flip], colors=[_RGB8["hip"]], radii=[0.05])
        )
        for j, name in enumerate(names):
            rec.log(f"{entity}/state/{name}", rr.Scalars([x[k, j]]))
        rec.log(f"{entity}/hip/height", rr.Scalars([kin["position_slope"][k, 1]]))
        rec.log(f"{entity}/hip/speed", rr.Scalars([kin["velocity_slope"][k, 0]]))
        rec.log(f"{entity}/stance_left", rr.Scalars([1.0 if st[k] == "left" else 0.0]))
        if u is not None and k < len(u):
            rec.log(f"{entity}/torque", rr.Scalars([u[k]]))
    if own:
        rec.flush()
        rec.disconnect()
    return rec
