"""Geometry: rigid transforms and the Euler convention, projection and pseudo-image, decalibration."""
