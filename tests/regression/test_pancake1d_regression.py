"""Regression: the 1D pancake with SPH and ASPH at N_gas = 64 to a/a_c = 1.5 must give the
stored profiles (tests/data/pancake1d_engine_*_n64.npz, made by
tools/make_regression_data.py).

Tolerance: the run is deterministic (the same binary and inputs give the same doubles),
and CI builds the same code with the same compiler on the same kind of machine, so the
answer should agree to round-off. 1e-9 relative (positions: 1e-9 of the box) leaves room
for a different libm or instruction selection while still failing for any change in the
physics (the smallest physics change we tried, alpha = 1.0 -> 0.99 in the viscosity,
moves the post-shock temperatures by ~1e-3 and fails it).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import ROOT

import sys
sys.path.insert(0, str(ROOT / "tools"))
from make_regression_data import run  # noqa: E402


@pytest.mark.parametrize("method", ["sph", "asph"])
def test_pancake1d_profiles_are_unchanged(method: str) -> None:
    stored = np.load(ROOT / "tests" / "data" / f"pancake1d_engine_{method}_n64.npz")
    now = run(method)
    assert now["steps"] == int(stored["steps"])
    assert np.abs(now["x"] - stored["x"]).max() < 1e-9
    for field in ("v", "rho", "u", "h"):
        a, b = now[field], stored[field]
        assert np.abs(a - b).max() <= 1e-9 * np.abs(b).max(), field
