"""Vehicle links over MAVLink 2; ``codec`` holds the one MAVLink set-up every part shares."""
