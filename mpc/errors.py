"""Exceptions raised by :mod:`mpc` at its boundary (bad configuration or bad inputs).

Numerical trouble inside a planning cycle never raises: it yields a fallback :class:`mpc.Plan`
whose status says why.
"""

from __future__ import annotations

__all__ = ["ConfigError", "MpcError", "ProblemShapeError", "SolverSetupError"]


class MpcError(ValueError):
    """Base class of every error :mod:`mpc` raises for bad input."""


class ConfigError(MpcError):
    """An :class:`mpc.MpcConfig` (or weights) field out of its allowed range."""


class ProblemShapeError(MpcError):
    """An input array with the wrong shape, a non-finite entry, or an out-of-range argument."""


class SolverSetupError(MpcError):
    """The requested solver backend is not installed or rejected the problem at set-up."""
