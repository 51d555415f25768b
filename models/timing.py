"""Wall-clock timing of pipeline stages, in milliseconds."""

from __future__ import annotations

import time


class StageTimer:
    """``lap(name)`` charges the time since the previous lap (or creation) to ``name``."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + 1e3 * (now - self._last)
        self._last = now
