"""Pedestrian tracking and Kalman prediction."""

from prediction.types import PredictedCrowd

__all__ = ["PredictedCrowd"]
