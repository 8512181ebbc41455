"""Recordings of learning runs (Rerun)."""

from torchpilco.logging.rerun import (
    close_recording,
    log_cost_curves,
    log_iteration,
    log_learning_curve,
    log_line_strips_2d,
    log_prediction,
    log_series,
    open_recording,
)

__all__ = [
    "close_recording",
    "log_cost_curves",
    "log_iteration",
    "log_learning_curve",
    "log_line_strips_2d",
    "log_prediction",
    "log_series",
    "open_recording",
]
