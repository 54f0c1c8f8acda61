"""Estimation: the field model assimilating ground-sensor readings (`Estimator`), the density
sources the Controller covers, the coarse sampling of a density for the CVT, and the measures of
an estimate against the truth."""

from cropduster.estimator.filter import Estimator

__all__ = ["Estimator"]
