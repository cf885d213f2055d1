"""A thread-safe least-recently-used map that makes a missing value on demand."""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Callable


class Lru:
    def __init__(self, capacity: int):
        self.capacity = capacity
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def __contains__(self, key) -> bool:
        with self._lock:
            return key in self._items

    def get(self, key, make: Callable):
        """The value of ``key``, made by ``make(key)`` when missing (outside the lock: two
        threads may both make it, the later one is kept)."""
        with self._lock:
            hit = self._items.get(key)
            if hit is not None:
                self._items.move_to_end(key)
                return hit
        value = make(key)
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.capacity:
                self._items.popitem(last=False)
        return value
