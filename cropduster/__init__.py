"""cropduster: a MAVLink mission planner for crop-dusting drone teams.

The pest density obeys a time-fractional (Caputo) or space-fractional (Riesz) diffusion
equation; drones go to the centroids of a density-weighted Centroidal Voronoi Tessellation and
spray by a feedback law (Cao, Chen & Li, "Multi-UAV-based optimal crop-dusting of anomalously
diffusing infestation of crops").
"""

__version__ = "0.1.0"
