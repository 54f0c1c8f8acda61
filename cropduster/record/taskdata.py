"""ISO 11783-10 TaskData of the as-applied map: ``TASKDATA/TASKDATA.XML`` (version 4.3) with a
completed task on the field's partfield, the product, the applicator, and a Type-2 grid
(``GRD00001.bin``, int32 per cell, row 0 the southernmost) of the applied rate as DDI 0x0002,
Actual Volume Per Area Application Rate (0.01 mm^3/m^2 per count: 1 L/ha = 10 000 counts).

Written and read through the ``isoxml`` package (xsdata bindings of the ISO 11783-10 schema).
The grid is in WGS84 degrees: its origin is the south-west corner of the map and its cell size
the map's cell edge in degrees at the map's centre, so it departs from the field-frame cells by
the tangent plane's curvature (millimetres over a field). A map in model units (no flow
calibration) is not written: a machine would read it as litres.
"""

from __future__ import annotations

from decimal import Decimal
from pathlib import Path

import isoxml.models.base.v4 as iso
import numpy as np
from isoxml.converter.np_grid import from_numpy_array_to_type_2, to_numpy_array
from isoxml.models.ddi_entities import DDEntity
from isoxml.util.isoxml_io import isoxml_from_path, isoxml_to_dir

from cropduster import __version__
from cropduster.geo import GeoOrigin
from cropduster.record.as_applied import AppliedGrid, AsApplied
from cropduster.record.job import Job

__all__ = ["write_taskdata", "read_taskdata_grid", "RATE_DDI", "grid_geometry"]

RATE_DDI = 0x0002  # Actual Volume Per Area Application Rate [mm^3/m^2]
_MM3_M2_PER_L_HA = 100.0  # 1 L/ha = 1e6 mm^3 / 1e4 m^2
GRID_FILE = "GRD00001"


def grid_geometry(grid: AppliedGrid, origin: GeoOrigin) -> tuple[float, float, float, float]:
    """(min_north_deg, min_east_deg, cell_north_deg, cell_east_deg): the map's south-west corner
    and its cell size in degrees (measured at the map's centre)."""
    ny, nx = grid.shape
    lat0, lon0, _ = origin.to_geodetic(grid.x0_m, grid.y0_m, 0.0)
    xc, yc = grid.x0_m + nx * grid.cell_m / 2, grid.y0_m + ny * grid.cell_m / 2
    lat_s, lon_c, _ = origin.to_geodetic(xc, yc - grid.cell_m / 2, 0.0)
    lat_n, _, _ = origin.to_geodetic(xc, yc + grid.cell_m / 2, 0.0)
    _, lon_w, _ = origin.to_geodetic(xc - grid.cell_m / 2, yc, 0.0)
    _, lon_e, _ = origin.to_geodetic(xc + grid.cell_m / 2, yc, 0.0)
    return lat0, lon0, lat_n - lat_s, lon_e - lon_w


def _deg(v: float) -> Decimal:
    """Degrees with the 9 decimals ISO 11783-10 positions carry."""
    return Decimal(f"{v:.9f}")


def _boundary(job: Job) -> iso.Polygon:
    """The field's outline (exterior and holes) as an ISOXML partfield boundary."""
    rings = [(job.field_polygon.exterior, iso.LineStringType.PolygonExterior)]
    rings += [(r, iso.LineStringType.PolygonInterior) for r in job.field_polygon.interiors]
    lsgs = []
    for ring, kind in rings:
        pts = []
        for x, y in ring.coords:
            lat, lon, _ = job.origin.to_geodetic(x, y, 0.0)
            pts.append(iso.Point(type=iso.PointType.Other, north=_deg(lat), east=_deg(lon)))
        lsgs.append(iso.LineString(points=pts, type=kind))
    return iso.Polygon(line_strings=lsgs, type=iso.PolygonType.PartfieldBoundary)


def write_taskdata(out: str | Path, applied: AsApplied, job: Job) -> Path | None:
    """``out``/TASKDATA/TASKDATA.XML and its grid file; None (nothing written) in model units."""
    if applied.unit != "L":
        return None
    grid = applied.grid
    ny, nx = grid.shape
    lat0, lon0, dlat, dlon = grid_geometry(grid, job.origin)
    ddi = DDEntity.from_id(RATE_DDI)
    grd = iso.Grid(
        minimum_north_position=_deg(lat0),
        minimum_east_position=_deg(lon0),
        cell_north_size=dlat,
        cell_east_size=dlon,
        maximum_column=nx,
        maximum_row=ny,
        filename=GRID_FILE,
        type=iso.GridType.GridType2,
        treatment_zone_code=1,
    )
    data = from_numpy_array_to_type_2(grid.l_ha * _MM3_M2_PER_L_HA, grd, [ddi])
    grd.filelength = len(data)
    zone = iso.TreatmentZone(
        code=1,
        designator="as applied",
        process_data_variables=[
            iso.ProcessDataVariable(process_data_ddi=bytes(ddi), process_data_value=0, product_id_ref="PDT1")
        ],
    )
    task = iso.Task(
        id="TSK1",
        designator=f"{job.field_name}: as applied",
        partfield_id_ref="PFD1",
        responsible_worker_id_ref="WKR1",
        status=iso.TaskStatus.Completed,
        treatment_zones=[zone],
        grids=[grd],
    )
    td = iso.Iso11783TaskData(
        management_software_manufacturer="cropduster",
        management_software_version=__version__,
        data_transfer_origin=iso.Iso11783TaskDataDataTransferOrigin.FMIS,
        partfields=[
            iso.Partfield(
                id="PFD1",
                designator=job.field_name[:32],
                area=int(round(job.field_polygon.area)),
                polygons=[_boundary(job)],
            )
        ],
        products=[iso.Product(id="PDT1", designator=job.product.name[:32])],
        workers=[
            iso.Worker(
                id="WKR1", last_name=job.operator.name[:32], license_number=job.operator.certificate[:32]
            )
        ],
        tasks=[task],
    )
    folder = Path(out) / "TASKDATA"
    folder.mkdir(parents=True, exist_ok=True)
    isoxml_to_dir(folder, td, {GRID_FILE: data})
    return folder / "TASKDATA.XML"


def read_taskdata_grid(folder: str | Path) -> tuple[np.ndarray, iso.Grid]:
    """The applied rate (L/ha, (rows, columns), row 0 southernmost) and the GRD element of the
    first task's grid in ``folder`` (a TASKDATA folder or its TASKDATA.XML)."""
    td, refs = isoxml_from_path(Path(folder))
    grd = td.tasks[0].grids[0]
    mm3_m2 = to_numpy_array(refs[grd.filename], grd, [DDEntity.from_id(RATE_DDI)])
    return mm3_m2.reshape(grd.maximum_row, grd.maximum_column) / _MM3_M2_PER_L_HA, grd
