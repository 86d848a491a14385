"""Exact-stamp pairing of the two messages of a cloud info (message_filters'
ExactTimeSynchronizer is not on PyPI). ROS-free: it pairs any two objects by an integer key."""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

__all__ = ["ExactStampPairer"]


class ExactStampPairer:
    """Pairs a "first" and a "second" item with the same stamp (nanoseconds), in any arrival
    order. Memory is bounded: when more than ``max_pending`` stamps wait for their partner, the
    oldest is discarded and counted in ``n_unpaired`` (its partner was lost or never sent)."""

    def __init__(self, max_pending: int = 10) -> None:
        self.max_pending = max_pending
        self._first: OrderedDict[int, Any] = OrderedDict()
        self._second: OrderedDict[int, Any] = OrderedDict()
        self.n_paired = 0
        self.n_unpaired = 0
        self.unpaired_stamps: list[int] = []  # most recent discarded stamps, for reports

    def add_first(self, stamp_ns: int, item: Any) -> tuple[Any, Any] | None:
        return self._add(stamp_ns, item, self._first, self._second, first=True)

    def add_second(self, stamp_ns: int, item: Any) -> tuple[Any, Any] | None:
        return self._add(stamp_ns, item, self._second, self._first, first=False)

    def _add(self, stamp_ns: int, item: Any, mine: OrderedDict, other: OrderedDict, *,
             first: bool) -> tuple[Any, Any] | None:
        partner = other.pop(stamp_ns, None)
        if partner is not None:
            self.n_paired += 1
            return (item, partner) if first else (partner, item)
        mine[stamp_ns] = item
        for queue in (self._first, self._second):
            while len(queue) > self.max_pending:
                old, _ = queue.popitem(last=False)
                self.n_unpaired += 1
                self.unpaired_stamps = (self.unpaired_stamps + [old])[-20:]
        return None

    @property
    def n_waiting(self) -> int:
        return len(self._first) + len(self._second)
