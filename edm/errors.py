"""Exceptions raised by :mod:`edm`."""

from __future__ import annotations

__all__ = ["EdmError", "OutOfStudyBoxError"]


class EdmError(ValueError):
    """Bad input to the entitativity model (wrong shape, non-finite, out of range)."""


class OutOfStudyBoxError(EdmError):
    """Group parameters outside the Table I study box, where the model is not fitted."""
