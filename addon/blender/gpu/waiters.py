"""Which viewports wait for which cells, so that a cell's half-made uploads are kept while some
viewport waits for it and given up when none does (each viewport's draw path is a waiter)."""

from __future__ import annotations


class Waiters:
    def __init__(self):
        self._by_cell: dict[tuple, set[int]] = {}

    def add(self, key, who):
        self._by_cell.setdefault(key, set()).add(id(who))

    def served(self, key):
        """The cell is whole: no one waits for it any more."""
        self._by_cell.pop(key, None)

    def leave(self, key, who) -> bool:
        """``who`` waits no more; returns whether no one does (the cell can be given up)."""
        waiting = self._by_cell.get(key)
        if waiting is None:
            return True
        waiting.discard(id(who))
        if waiting:
            return False
        del self._by_cell[key]
        return True

    def __contains__(self, key) -> bool:
        return key in self._by_cell

    def __bool__(self) -> bool:
        return bool(self._by_cell)
