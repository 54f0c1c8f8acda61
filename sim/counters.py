"""Counters keyed on what clients send, bounded so that invented names cannot grow memory."""

from __future__ import annotations

from collections import Counter

MAX_EXAMPLES = 256  # distinct "kind:detail" keys kept; beyond them only the kind's total grows
OTHER = "*"  # the detail of the overflow key of each kind: "param_read:*"


class BoundedCounter(Counter):
    """A Counter of ``"kind:detail"`` keys (e.g. ``"param_read:FOO"``) whose table of distinct
    keys is capped at MAX_EXAMPLES: a new key past the cap is counted under ``"kind:*"``. Kinds
    are names in the code, so the table stays bounded; ``by_kind()`` has the exact totals."""

    def __setitem__(self, key: str, value: int) -> None:
        if key not in self and len(self) >= MAX_EXAMPLES:
            other = key.split(":", 1)[0] + ":" + OTHER
            if other != key:  # ``c[new] += n`` arrives here as ``c[new] = 0 + n``: add n
                key, value = other, self.get(other, 0) + value
        super().__setitem__(key, value)

    def by_kind(self) -> Counter:
        """Totals by the part of each key before its first ':'."""
        out: Counter = Counter()
        for k, n in self.items():
            out[k.split(":", 1)[0]] += n
        return out
