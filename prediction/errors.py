"""Exceptions raised by :mod:`prediction`.

Every exception subclasses :class:`ValueError` (bad input at a boundary), so callers that only
care about "the input was wrong" can catch ``ValueError``.
"""

from __future__ import annotations

import enum
from pathlib import Path

__all__ = [
    "DatasetError",
    "FrameError",
    "FrameRejectedError",
    "PredictionError",
    "RejectReason",
]


class PredictionError(ValueError):
    """Bad input to the prediction package (wrong shape, non-finite, out of range)."""


class RejectReason(enum.Enum):
    """Why :meth:`prediction.TrackBank.update` refused a frame."""

    MALFORMED = "malformed"
    """Wrong type, shape or missing key (see the message for the field)."""
    NON_FINITE = "non_finite"
    """A NaN or infinite stamp, position or velocity."""
    DUPLICATE_ID = "duplicate_id"
    """The same track id appears twice in one frame."""
    OUT_OF_ORDER = "out_of_order"
    """The frame's stamp is older than the bank's latest accepted stamp."""
    DUPLICATE_STAMP = "duplicate_stamp"
    """The frame's stamp equals the bank's latest accepted stamp."""


class FrameError(PredictionError):
    """A frame that fails validation.

    Attributes
    ----------
    reason : RejectReason
        Machine-readable category of the failure.
    field : str
        The offending field, e.g. ``"positions"`` or ``"stamp"``.
    """

    def __init__(self, message: str, *, reason: RejectReason, field: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.field = field


class FrameRejectedError(FrameError):
    """A frame refused by :meth:`prediction.TrackBank.update`; the bank's state is unchanged.

    The bank counts every rejection in :attr:`prediction.TrackBank.rejected` before raising.
    """


class DatasetError(PredictionError):
    """A malformed trajectory file (column count, non-numeric, duplicates, empty, non-finite).

    Attributes
    ----------
    path : pathlib.Path
        The file that failed to load.
    line : int or None
        1-based line number of the offending row, or None when the problem is not on one line.
    """

    def __init__(self, message: str, *, path: Path | str, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else f"{self.path}"
        super().__init__(f"{where}: {message}")
