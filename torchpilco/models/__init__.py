"""Dynamics models."""

from torchpilco.models.events import EventGPDynamicsModel
from torchpilco.models.gp_dynamics import FitConfig, GPDynamicsModel, ModelCache

__all__ = ["EventGPDynamicsModel", "FitConfig", "GPDynamicsModel", "ModelCache"]
