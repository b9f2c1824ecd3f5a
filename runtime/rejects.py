"""Refused inputs, counted by kind; the first of each kind is logged (one clear line, not a flood)."""

from __future__ import annotations

import logging
from collections import Counter


class Rejects:
    """What one service refused: `counts` by kind (what its Health reports)."""

    def __init__(self, who: str, logger: logging.Logger) -> None:
        self.who = who
        self.log = logger
        self.counts: Counter[str] = Counter()
        self._logged: set[str] = set()

    def add(self, kind: str, detail: str) -> None:
        self.counts[kind] += 1
        if kind not in self._logged:
            self._logged.add(kind)
            self.log.warning("%s rejected an input (%s): %s", self.who, kind, detail)
