"""Dynamics models."""

from torchpilco.models.gp_dynamics import FitConfig, GPDynamicsModel, ModelCache

__all__ = ["FitConfig", "GPDynamicsModel", "ModelCache"]
