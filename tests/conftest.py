"""Shared fixtures: dtypes with their tolerances in one table (as in kornia / roma)."""

import pytest
import torch

# Absolute tolerances by dtype for quantities of order one (angles in rad, unit vectors).
TOL = {torch.float32: 2e-5, torch.float64: 1e-11}


@pytest.fixture(params=[torch.float32, torch.float64], ids=["f32", "f64"])
def dtype(request):
    return request.param


@pytest.fixture
def tol(dtype):
    return TOL[dtype]


@pytest.fixture
def gen():
    return torch.Generator().manual_seed(1234)
