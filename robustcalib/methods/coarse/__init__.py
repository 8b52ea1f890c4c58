"""Coarse stages for calibrating from a rough guess (:mod:`robustcalib.methods.coarse.base` says what they return)."""

from robustcalib.methods.coarse.base import AXES, CoarseEstimate

__all__ = ["AXES", "CoarseEstimate"]
