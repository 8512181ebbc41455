"""Test configuration: float64 everywhere, seeded random number generators."""

from __future__ import annotations

import importlib.util
import os
import random

import numpy as np
import pytest
import torch

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("TORCHPILCO_SMOKE_TEST", "1")

# float64 already at collection time, for tensors built in parametrize lists
torch.set_default_dtype(torch.float64)


@pytest.fixture(autouse=True)
def _float64_and_seed():
    """Every test starts in float64 with fixed seeds."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    torch.manual_seed(0)
    np.random.seed(0)  # noqa: NPY002 -- seeds the legacy global RNG that third-party code uses
    random.seed(0)
    yield
    torch.set_default_dtype(old)


def pytest_collection_modifyitems(config, items):
    """Skip ``slow`` tests unless they are asked for with ``-m slow``."""
    if "slow" in (config.getoption("-m") or ""):
        return
    skip = pytest.mark.skip(reason="slow experiment: run with `pytest -m slow`")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(params=["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
def device(request) -> torch.device:
    """The devices to run device-generic tests on (CUDA when there is one)."""
    return torch.device(request.param)


@pytest.fixture
def benchmark_script():
    """``benchmark_script(name)``: ``benchmarks/<name>.py`` as a module (benchmarks/ is
    not a package)."""

    def load(name: str):
        path = os.path.join(os.path.dirname(__file__), "..", "benchmarks", f"{name}.py")
        spec = importlib.util.spec_from_file_location(f"{name}_benchmark", path)
        assert spec is not None and spec.loader is not None, path
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
