"""Which world a learning batch flies in: torque batches in the main world, force batches in the random
world collection (cycled) unless ``bootstrap.force_worlds = main``."""

from __future__ import annotations

from ..config import Config
from ..scenes import World, WorldCollection

__all__ = ["EpisodeWorlds"]


class EpisodeWorlds:
    """The worlds of a run's batches; the collection is built on first use (seed: world.seed + 1)."""

    def __init__(self, cfg: Config, main: World):
        self.cfg, self.main = cfg, main
        self._collection: WorldCollection | None = None

    def world(self, kind: str, index: int) -> World:
        """The world of the ``index``-th batch of ``kind`` ("torque" | "force")."""
        b = self.cfg.bootstrap
        if kind == "torque" or b.force_worlds == "main":
            return self.main
        if self._collection is None:
            self._collection = WorldCollection(seed=self.cfg.world.seed + 1, size=b.collection_size)
        return self._collection[index % b.collection_size]
