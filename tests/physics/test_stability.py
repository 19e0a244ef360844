"""The stability suite (issue 14; docs/stability.md): each case of asph.stability run small
and its numbers held within their bounds against the exact answers (asph.reference.noh,
asph.reference.riemann, asph.reference.sedov, the homologous compression's 1/(1 - t)).  `asph check --stability`
prints the same table.  The measured numbers are in docs/stability.md and in each case's
bounds in asph/stability.py."""
from __future__ import annotations

import math

import pytest

from asph import stability

pytestmark = pytest.mark.stability

CASES = {c.name: c for c in stability.cases()}
PARAMS = [pytest.param(n, marks=pytest.mark.slow) if c.slow else n for n, c in CASES.items()]


@pytest.mark.parametrize("name", PARAMS)
def test_stability_case_within_its_bounds(name: str) -> None:
    result = stability.run_case(CASES[name])
    outside = {m.name: (result.values.get(m.name, math.nan), m.lo, m.hi)
               for m in result.case.metrics if not m.holds(result.values.get(m.name, math.nan))}
    assert not outside, f"{name}: outside the bounds (value, lo, hi): {outside}"


def test_every_case_has_a_bound_that_can_fail() -> None:
    for case in CASES.values():
        bounded = [m for m in case.metrics if m.lo != -math.inf or m.hi != math.inf]
        assert bounded, case.name


def test_the_command_prints_the_table() -> None:
    from conftest import asph_cli
    proc = asph_cli("check", "--stability", "--quick")
    assert proc.returncode == 0, proc.stderr + proc.stdout
    assert "noh1d_wall" in proc.stdout and "post-shock density" in proc.stdout
    assert "4 of 4 cases within their bounds" in proc.stdout
    assert "pancake2d tilted 64^2 to 5 a_c" in proc.stdout     # the rows kept for the cases not met
