"""Rerun recordings of learning runs: predictions against reality, and cost curves.

Reusable functions on a ``rerun.RecordingStream`` (Rerun 0.41 API). The layout a
:class:`~torchpilco.PILCO` run writes, one ``.rrd`` file per run::

    iterations/<k>/state/<name>/{mean, upper, lower, actual}   timeline "time" (s)
    iterations/<k>/cost/{predicted, upper, lower, incurred}     timeline "time" (s)
    learning_curve/{predicted, incurred}                         timelines "iteration",
                                                                 "data_seconds"

``upper``/``lower`` are the mean plus/minus two standard deviations. Open a file
with ``rerun run.rrd``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import rerun as rr

__all__ = [
    "open_recording",
    "close_recording",
    "log_series",
    "log_prediction",
    "log_cost_curves",
    "log_learning_curve",
    "log_iteration",
    "log_line_strips_2d",
]

_COLORS = {
    "mean": (31, 119, 180),
    "upper": (158, 202, 225),
    "lower": (158, 202, 225),
    "actual": (0, 0, 0),
    "predicted": (31, 119, 180),
    "incurred": (214, 39, 40),
}


def _as_array(x, name: str, ndim: int) -> np.ndarray:
    """``x`` (array, list or tensor) as a float64 numpy array with ``ndim`` dims."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {a.shape}")
    return a


def open_recording(
    path: str | os.PathLike, app_id: str = "torchpilco", recording_id: str | None = None
) -> rr.RecordingStream:
    """A recording stream that writes to the ``.rrd`` file ``path``.

    Args:
        path: the output file (its folder is created).
        app_id: Rerun application id.
        recording_id: optional recording id (Rerun draws one if omitted).

    Returns:
        The ``rr.RecordingStream``; call ``rec.flush()`` to write pending data.
    """
    path = os.fspath(path)
    folder = os.path.dirname(path)
    if folder:
        os.makedirs(folder, exist_ok=True)
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    rec.save(path)
    return rec


def close_recording(rec: rr.RecordingStream) -> None:
    """Flush and finish a file recording (writes the file's footer; log nothing after)."""
    rec.flush()
    rec.disconnect()


def log_series(
    rec: rr.RecordingStream,
    path: str,
    times: Sequence[float] | np.ndarray,
    values: Sequence[float] | np.ndarray,
    timeline: str = "time",
    name: str | None = None,
    color: Sequence[int] | None = None,
    sequence: bool = False,
) -> None:
    """One scalar time series in one call (columnar).

    Args:
        rec: the recording.
        path: entity path.
        times: `T` times (seconds, or integers with ``sequence=True``).
        values: `T` values.
        timeline: the timeline's name.
        name: legend name of the series.
        color: RGB colour of the line.
        sequence: the timeline is a sequence (integers) instead of a duration.
    """
    t = _as_array(times, "times", 1)
    v = _as_array(values, "values", 1)
    if t.shape != v.shape:
        raise ValueError(f"times {t.shape} and values {v.shape} must have the same length")
    index = (
        rr.TimeColumn(timeline, sequence=t.astype(np.int64))
        if sequence
        else rr.TimeColumn(timeline, duration=t)
    )
    rec.send_columns(path, indexes=[index], columns=rr.Scalars.columns(scalars=v))
    if name is not None or color is not None:
        rec.log(
            path,
            rr.SeriesLines(names=name, colors=None if color is None else [list(color)]),
            static=True,
        )


def log_prediction(
    rec: rr.RecordingStream,
    path: str,
    times: Sequence[float] | np.ndarray,
    mean: np.ndarray,
    std: np.ndarray,
    actual: np.ndarray | None = None,
    names: Sequence[str] | None = None,
) -> None:
    """Predicted state means with 2-sigma bands, and the trajectory that happened.

    Args:
        rec: the recording.
        path: entity path prefix; each dimension goes to ``path/<name>/...``.
        times: `T` times (s) on the ``"time"`` timeline.
        mean: `T x D` predicted means.
        std: `T x D` predicted standard deviations.
        actual: optional `T' x D` observed states (``T' <= T``, e.g. an episode that ended early).
        names: `D` names of the dimensions (default ``x0, x1, ...``).
    """
    t = _as_array(times, "times", 1)
    m = _as_array(mean, "mean", 2)
    s = _as_array(std, "std", 2)
    if m.shape != s.shape or m.shape[0] != t.shape[0]:
        raise ValueError(f"mean {m.shape}, std {s.shape} and times {t.shape} do not match")
    D = m.shape[1]
    names = [f"x{i}" for i in range(D)] if names is None else list(names)
    if len(names) != D:
        raise ValueError(f"names has {len(names)} entries for {D} dimensions")
    a = None if actual is None else _as_array(actual, "actual", 2)
    if a is not None and (a.shape[1] != D or a.shape[0] > t.shape[0]):
        raise ValueError(f"actual {a.shape} does not fit mean {m.shape}")
    for d, nm in enumerate(names):
        base = f"{path}/{nm}"
        log_series(rec, f"{base}/mean", t, m[:, d], name="predicted mean", color=_COLORS["mean"])
        log_series(
            rec, f"{base}/upper", t, m[:, d] + 2 * s[:, d], name="+2 sd", color=_COLORS["upper"]
        )
        log_series(
            rec, f"{base}/lower", t, m[:, d] - 2 * s[:, d], name="-2 sd", color=_COLORS["lower"]
        )
        if a is not None:
            log_series(
                rec,
                f"{base}/actual",
                t[: a.shape[0]],
                a[:, d],
                name="actual",
                color=_COLORS["actual"],
            )


def log_cost_curves(
    rec: rr.RecordingStream,
    path: str,
    times: Sequence[float] | np.ndarray,
    predicted_mean: np.ndarray,
    predicted_std: np.ndarray | None = None,
    incurred: np.ndarray | None = None,
) -> None:
    """Predicted expected cost per time step (with a 2-sigma band) and the incurred cost.

    Args:
        rec: the recording.
        path: entity path prefix.
        times: `T` times (s).
        predicted_mean: `T` predicted ``E[c(x_t)]``.
        predicted_std: optional `T` predicted ``sqrt(var[c(x_t)])``.
        incurred: optional `T'` costs of the states that happened (``T' <= T``).
    """
    t = _as_array(times, "times", 1)
    m = _as_array(predicted_mean, "predicted_mean", 1)
    log_series(rec, f"{path}/predicted", t, m, name="predicted", color=_COLORS["predicted"])
    if predicted_std is not None:
        s = _as_array(predicted_std, "predicted_std", 1)
        log_series(rec, f"{path}/upper", t, m + 2 * s, name="+2 sd", color=_COLORS["upper"])
        log_series(rec, f"{path}/lower", t, m - 2 * s, name="-2 sd", color=_COLORS["lower"])
    if incurred is not None:
        c = _as_array(incurred, "incurred", 1)
        log_series(
            rec, f"{path}/incurred", t[: c.shape[0]], c, name="incurred", color=_COLORS["incurred"]
        )


def log_learning_curve(
    rec: rr.RecordingStream,
    iteration: int,
    data_seconds: float,
    predicted: float,
    incurred: float,
    path: str = "learning_curve",
) -> None:
    """One point of the learning curve (cost per time step against data and iteration).

    Args:
        rec: the recording.
        iteration: the iteration's index (``"iteration"`` sequence timeline).
        data_seconds: seconds of data the model was trained on (``"data_seconds"`` timeline).
        predicted: expected cost per time step predicted before the trial.
        incurred: cost per time step of the trial.
        path: entity path prefix.
    """
    rec.reset_time()
    rec.set_time("iteration", sequence=int(iteration))
    rec.set_time("data_seconds", duration=float(data_seconds))
    for key, value in (("predicted", predicted), ("incurred", incurred)):
        if np.isfinite(value):
            rec.log(f"{path}/{key}", rr.Scalars(float(value)))
    rec.log(
        f"{path}/predicted",
        rr.SeriesLines(names="predicted", colors=[list(_COLORS["predicted"])]),
        static=True,
    )
    rec.log(
        f"{path}/incurred",
        rr.SeriesLines(names="incurred", colors=[list(_COLORS["incurred"])]),
        static=True,
    )
    rec.reset_time()


def log_iteration(
    rec: rr.RecordingStream,
    iteration: int,
    dt: float,
    predicted_mean: np.ndarray,
    predicted_std: np.ndarray,
    actual: np.ndarray | None,
    cost_mean: np.ndarray,
    cost_std: np.ndarray | None,
    cost_incurred: np.ndarray | None,
    names: Sequence[str] | None = None,
    path: str = "iterations",
) -> None:
    """Everything of one iteration: state predictions against the trial, and the costs.

    Args:
        rec: the recording.
        iteration: the iteration's index (names the entity ``path/<iteration>``).
        dt: seconds per time step.
        predicted_mean: `(T+1) x D` predicted state means.
        predicted_std: `(T+1) x D` predicted state standard deviations.
        actual: `(T'+1) x D` observed states of the trial (or None).
        cost_mean: `T+1` predicted expected costs.
        cost_std: `T+1` predicted cost standard deviations (or None).
        cost_incurred: `T'+1` incurred costs (or None).
        names: `D` state names.
        path: entity path prefix.
    """
    m = _as_array(predicted_mean, "predicted_mean", 2)
    times = dt * np.arange(m.shape[0])
    base = f"{path}/{int(iteration):03d}"
    rec.reset_time()
    log_prediction(rec, f"{base}/state", times, m, predicted_std, actual, names)
    log_cost_curves(rec, f"{base}/cost", times, cost_mean, cost_std, cost_incurred)


def log_line_strips_2d(
    rec: rr.RecordingStream,
    path: str,
    times: Sequence[float] | np.ndarray,
    strips: Sequence[Sequence[np.ndarray]],
    color: Sequence[int] = (0, 0, 0),
) -> None:
    """A 2-D drawing per time step (e.g. the cart-pole's cart and pole).

    Args:
        rec: the recording.
        path: entity path.
        times: `T` times (s) on the ``"time"`` timeline.
        strips: for each time step, a list of `k x 2` polylines.
        color: RGB colour.
    """
    t = _as_array(times, "times", 1)
    if len(strips) != t.shape[0]:
        raise ValueError(f"{len(strips)} drawings for {t.shape[0]} times")
    for ti, s in zip(t, strips, strict=True):
        rec.set_time("time", duration=float(ti))
        rec.log(path, rr.LineStrips2D([np.asarray(p, dtype=np.float64) for p in s], colors=[color]))
    rec.reset_time()
