"""Ground sensors' readings, one place to import them from: the schema and its JSON wire form
(cropduster.sensors.readings: Reading, WindReading, ReadingBatch, encode, decode) and their
validation against a mission (cropduster.sensors.checks: ReadingValidator, Checked, REJECT_REASONS)."""

from cropduster.sensors.checks import REJECT_REASONS, Checked, ReadingValidator
from cropduster.sensors.readings import (
    FIELDS,
    Reading,
    ReadingBatch,
    ReadingError,
    WindReading,
    decode,
    encode,
    encode_many,
)

__all__ = [
    "FIELDS",
    "REJECT_REASONS",
    "Checked",
    "Reading",
    "ReadingBatch",
    "ReadingError",
    "ReadingValidator",
    "WindReading",
    "decode",
    "encode",
    "encode_many",
]
