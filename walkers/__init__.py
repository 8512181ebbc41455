"""walkers: legged-locomotion simulators as Gymnasium environments.

This package does not import torchpilco.
"""

__all__: list[str] = []
