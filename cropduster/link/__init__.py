"""Vehicle links over MAVLink 2.

- ``vehicle``: the one async interface (``VehicleLink``, ``LinkConfig``, ``Setpoint``,
  ``VehicleState``).
- ``connect``: ``open_vehicle``, which picks the backend from the HEARTBEAT.
- ``ardupilot``: ArduCopter in GUIDED over our own MAVLink plumbing (pymavlink dialect).
- ``px4``: PX4 in OFFBOARD through MAVSDK.
- ``transport``: ``tcp:`` / ``udpin:`` / ``udpout:`` / serial connection strings.
- ``tlog``: the .tlog writer; ``codec``: the one MAVLink set-up (dialect, signing, parser).
"""
