"""Exceptions raised by :mod:`bench` for bad input (every one is a :class:`ValueError`)."""

from __future__ import annotations

__all__ = ["BenchError", "ReplayConfigError", "ScenarioError"]


class BenchError(ValueError):
    """Base class of every error :mod:`bench` raises for bad input."""


class ReplayConfigError(BenchError):
    """An impossible replay option (unknown planner, bad count, bad path, ...).

    The message names the option, what was expected and what came.
    """


class ScenarioError(BenchError):
    """No episode of the requested kind can be built from the recording (say why)."""
