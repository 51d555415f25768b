"""Wall-clock timing of pipeline stages, in milliseconds."""

from __future__ import annotations

import time
from collections.abc import Callable


class StageTimer:
    """``lap(name)`` charges the time since the previous lap (or creation) to ``name``, then
    calls ``on_lap`` (a cancellation check between stages, for instance)."""

    def __init__(self, on_lap: Callable[[], None] | None = None) -> None:
        self.ms: dict[str, float] = {}
        self._on_lap = on_lap
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + 1e3 * (now - self._last)
        self._last = now
        if self._on_lap is not None:
            self._on_lap()
