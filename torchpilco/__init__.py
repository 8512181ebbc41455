"""torchpilco: data-efficient model-based policy search (PILCO) in PyTorch and GPyTorch."""

from torchpilco.distributions import Gaussian, Particles, Prediction

__version__ = "0.1.0"

__all__ = ["Gaussian", "Particles", "Prediction", "__version__"]
