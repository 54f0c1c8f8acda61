"""In-process simulation: the closed loop of `cropduster simulate`, its truth world and vehicles,
single runs to their outputs, sweeps and the mission bundles they travel as."""
