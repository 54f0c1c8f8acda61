"""Guidance: the drones' virtual dynamics (`dynamics`), routes kept inside the field (`routes`),
the spray laws (`laws`) and the lawnmower baseline (`lawnmower`)."""
