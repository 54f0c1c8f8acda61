"""The application record: litres from the pump's calibration, the as-applied map rebuilt from
the vehicles' tlogs, its GIS files (GeoJSON, shapefile, ISO 11783-10 TaskData, PNG) and the
record a regulator asks for (record.json, record.html).

Modules, one job each: calibration (PWM <-> L/min), job (what the record needs from a mission),
flightlog (a vehicle's tlog -> arrays), as_applied (the map), gis_files, taskdata, figure (the
map's files), html and record (the record), synthetic (tlogs for tests and benches). This
package's import is light (the calibration and the job); the writers load with record.record.
"""

from cropduster.record.calibration import FlowCalibration
from cropduster.record.job import FlowModel, Job, OperatorInfo, ProductInfo, job_from_mission

__all__ = ["FlowCalibration", "FlowModel", "Job", "OperatorInfo", "ProductInfo", "job_from_mission"]
