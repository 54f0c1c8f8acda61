"""The planner service behind `cropduster fly`: a drone actor per vehicle, the controller tick,
the clocks, the pump watchdog, the recorder and the run directory."""
