"""A bounded latest-value slot: the only thing a producer thread and the view share for new frames.

``put`` never blocks and never grows: it overwrites the value the view has not taken yet and counts
it as *dropped for the view*. So a slow browser (or a slow render loop) can never slow the device
link down; it only sees fewer of the frames, and says how many it missed.
"""

from __future__ import annotations

import threading
from typing import Generic, TypeVar

T = TypeVar("T")


class LatestSlot(Generic[T]):
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: T | None = None
        self._fresh = False
        self.published = 0
        self.dropped = 0

    def put(self, value: T) -> None:
        with self._lock:
            if self._fresh:
                self.dropped += 1
            self._value = value
            self._fresh = True
            self.published += 1

    def take(self) -> T | None:
        """The newest value not taken yet, or None."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            return self._value

    def counts(self) -> tuple[int, int]:
        """(published, dropped for the view)."""
        with self._lock:
            return self.published, self.dropped
