"""The pump guard that runs on the autopilot: its Lua script (pump_guard.lua), the CDG_*
parameters and configuration hash made from a mission (config), ArduPilot's flat-earth Location
arithmetic the vertices are written in (apgeo), MAVLink FTP (ftp_codec, and the ftp client that
uploads the script), what the guard reports (monitor), the sequence that prepares a vehicle
(prepare) and a guard installed beforehand in emulated vehicles (install)."""

from pathlib import Path

SCRIPT_PATH = Path(__file__).with_name("pump_guard.lua")
SCRIPT_NAME = "pump_guard.lua"

__all__ = ["SCRIPT_NAME", "SCRIPT_PATH"]
