"""asph: Adaptive Smoothed Particle Hydrodynamics coupled to Particle-Mesh gravity.

The compiled engine (``asph._engine``) is imported lazily by :mod:`asph.engine`, so the
pure-Python parts (scene reading, reference solvers, analysis) import without it.
"""
from __future__ import annotations

__version__ = "0.1.0"


class AsphError(Exception):
    """Base class of every error asph raises on purpose."""


class SceneError(AsphError, ValueError):
    """A scene file (or an override) is malformed, unknown or inconsistent."""


class InitialConditionError(AsphError, ValueError):
    """Initial conditions that the engine must not start from (NaN, outside the box, ...)."""


class FortranError(AsphError, RuntimeError):
    """The Fortran engine returned a non-zero error code; the message is the engine's.

    ``code`` is the engine's error code (asph_errors.f90): 2 bad input, 3 the state went
    bad during the run (NaN, u <= 0, ...), 4 an option not available yet, 5 internal,
    6 a file could not be read or written.
    """

    def __init__(self, message: str, code: int = 5, facts: dict | None = None) -> None:
        super().__init__(message)
        self.code = code
        #: for a state error (code 3): the step, the particle id (-1: none), the step dt,
        #: the criterion that limited dt, the failing quantity; and ``crash_dump``, the path
        #: of the crash dump the driver wrote (None if none was written)
        self.facts: dict = dict(facts or {})
        self.crash_dump: object | None = None  # a pathlib.Path

    @property
    def step(self) -> int | None:
        return self.facts.get("step")

    @property
    def particle(self) -> int | None:
        return self.facts.get("particle")

    @property
    def dt(self) -> float | None:
        return self.facts.get("dt")

    @property
    def criterion(self) -> str | None:
        return self.facts.get("criterion")

    @property
    def quantity(self) -> str | None:
        return self.facts.get("quantity")

    @property
    def is_input_error(self) -> bool:
        return self.code in (2, 4, 6)
