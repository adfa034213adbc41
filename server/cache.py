"""The server's one bounded cache: recent results, uploads, kept models, workspaces, plans and A/B results
each live in a :class:`BoundedCache` (used from the HTTP threads, the model worker and the viser threads)."""
from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Callable, Generic, Optional, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class BoundedCache(Generic[K, V]):
    """At most ``capacity`` entries; reading or writing one makes it the most recent, and the least recent
    leaves first. Thread-safe."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"a cache holds at least one entry, not {capacity}")
        self.capacity = capacity
        self._items: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()

    def put(self, key: K, value: V) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            self._evict()

    def get(self, key: K) -> Optional[V]:
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def get_or_create(self, key: K, make: Callable[[K], V]) -> V:
        """The entry of ``key``, made by ``make(key)`` (under the lock: made once) when there is none."""
        with self._lock:
            value = self._items.get(key)
            if value is None:
                value = self._items[key] = make(key)
            self._items.move_to_end(key)
            self._evict()
            return value

    def pop(self, key: K) -> Optional[V]:
        with self._lock:
            return self._items.pop(key, None)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()

    def keys(self) -> list[K]:
        """Oldest first."""
        with self._lock:
            return list(self._items)

    def items(self) -> list[tuple[K, V]]:
        with self._lock:
            return list(self._items.items())

    def values(self) -> list[V]:
        with self._lock:
            return list(self._items.values())

    def __contains__(self, key: K) -> bool:
        with self._lock:
            return key in self._items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def _evict(self) -> None:
        while len(self._items) > self.capacity:
            self._items.popitem(last=False)
