"""Guidance: the drones' virtual dynamics, routes kept inside the field, the spray laws, and the
lawnmower baseline."""
