"""Test-wide fixtures."""

from __future__ import annotations

import os

import pytest
import torch

# Headless rendering for MuJoCo / DMC; set before any test imports an env.
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _seed():
    """Every test starts from the same torch seed."""
    torch.manual_seed(0)
