"""The renderers of a simulator's worlds: the one flown in, and the previous world's kept open.

Why keep one: bootstrapping alternates the main world with the force episodes' worlds, so keeping the
previous world's renderer (BVH, shading tables, worker processes) halves its renderer builds. Why hand
workers over: a new world's renderer that started its own workers would fork, and after a fork the parent
pays a copy-on-write fault on every page it writes next (benchmarks/README.md); instead it takes the
retired renderer's workers, which load its world by a job (``take_workers``).
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["WorldRenderers"]


class WorldRenderers:
    """``make(world) -> renderer``; ``world``, ``renderer``: the world flown in and its renderer;
    ``parked``: (world, renderer) of the previous (or a prepared) world, or None."""

    def __init__(self, make: Callable[[object], object]):
        self._make = make
        self.world, self.renderer = None, None
        self.parked: tuple[object, object] | None = None

    def switch(self, world) -> object:
        """Fly in ``world`` from now on -> its renderer: the parked one if it is ``world``'s, else a new
        one that takes the parked one's workers (which is closed); the current one is parked. A no-op for
        the world flown in (the same object)."""
        if world is self.world:
            return self.renderer
        previous = None if self.renderer is None else (self.world, self.renderer)
        parked, self.parked = self.parked, None
        if parked is not None and parked[0] is world:
            self.renderer = parked[1]
        else:
            self.renderer = self._taking(world, parked and parked[1])
        self.parked, self.world = previous, world
        return self.renderer

    def prepare(self, world) -> None:
        """Build ``world``'s renderer and start its workers now, parked in place of the parked one, so
        that ``switch(world)`` later finds it ready (bootstrapping prepares the next batch's world while
        the workers render this one). A no-op for the world flown in or the one parked."""
        if world is self.world or (self.parked is not None and self.parked[0] is world):
            return
        parked, self.parked = self.parked, None
        self.parked = (world, self._taking(world, parked and parked[1]))
        self.parked[1].start_workers()

    def _taking(self, world, retired) -> object:
        """A new renderer for ``world`` that takes ``retired``'s workers, if any, then closes it."""
        renderer = self._make(world)
        if retired is not None:
            renderer.take_workers(retired)
            retired.close()
        return renderer

    def close(self) -> None:
        """Close both renderers (their worker processes stop)."""
        if self.renderer is not None:
            self.renderer.close()
        if self.parked is not None:
            self.parked[1].close()
            self.parked = None
