"""The truth world as an observer: one host of the mission's truth fed by each drone's position
and pump output (``host.WorldHost``, also what the emulator's world runs in-process), and the
`cropduster world` service that feeds it from the vehicles' own MAVLink telemetry."""
