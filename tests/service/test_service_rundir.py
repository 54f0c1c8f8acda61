"""readings.csv's common row (an integer sensor's accepted reading) is written without the csv
module, and must be the very bytes the csv writer gives for it; a reader gets the numbers back."""

from __future__ import annotations

import csv
import io

from hypothesis import given, settings
from hypothesis import strategies as st

from cropduster.sensors import Reading
from cropduster.service.rundir import READING_COLUMNS, RunDirectory

_FLOATS = st.floats(allow_nan=False, allow_infinity=False)


def csv_row(cells: list[object]) -> str:
    """One row as the csv module writes it (its default dialect, as RunDirectory opens it)."""
    buf = io.StringIO(newline="")
    csv.writer(buf).writerow(cells)
    return buf.getvalue()


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.floats(0, 1e7, allow_nan=False),
            st.integers(0, 2**63 - 1),
            _FLOATS,
            _FLOATS,
            _FLOATS,
            _FLOATS,
            st.sampled_from(["accepted", "negative", "clock", 'malformed: x, "y"']),
            st.sampled_from(["", "a reason, with a comma"]),
        ),
        min_size=1,
        max_size=20,
    )
)
def test_readings_rows_are_the_csv_writers_bytes(tmp_path_factory, rows):
    out = tmp_path_factory.mktemp("run")
    rd = RunDirectory(out)
    want = csv_row(list(READING_COLUMNS))
    for t_rx, sensor, t, x, y, v, status, reason in rows:
        r = Reading(sensor, t, x, y, v)
        rd.reading(t_rx, r, status, reason)
        want += csv_row([repr(round(t_rx, 6)), sensor, repr(t), repr(x), repr(y), repr(v), status, reason])
    rd.close()
    got = (out / "readings.csv").read_bytes().decode()
    assert got == want
    assert rd.counts["readings"] == len(rows)
    back = list(csv.DictReader(io.StringIO(got, newline="")))
    assert [float(b["value"]) for b in back] == [r[5] for r in rows]
