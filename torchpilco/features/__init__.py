"""Features of the state: moment-matched angle augmentation and feature maps."""

from torchpilco.features.angles import (
    AngleFeatures,
    ChainFeatures,
    FeatureMap,
    LinearFeatures,
    TrigFeatures,
    augment_angles,
    augment_angles_points,
    gaussian_sin,
    sin_cos_moments,
)
from torchpilco.features.sis import SISResult, sis_features, sure_independence_screening

__all__ = [
    "SISResult",
    "sis_features",
    "sure_independence_screening",
    "AngleFeatures",
    "ChainFeatures",
    "FeatureMap",
    "LinearFeatures",
    "TrigFeatures",
    "augment_angles",
    "augment_angles_points",
    "gaussian_sin",
    "sin_cos_moments",
]
