"""Random worlds with varied nearness profiles, so that learned tensors average over many environments.

Each world is a textured ground plus boxes, cylinders and blobs at random distances (0.5–30 m from the
edge of the goal's clear ball) in one of three layouts:
  field:   sparse objects far away (5–30 m), mostly sky and ground — small, smooth nearness;
  clutter: many objects close by (≤ 12 m) — large nearness all around;
  room:    an enclosing room (sometimes without a ceiling) with objects inside — near walls everywhere.
Textures, their scale (tile 0.3–2 m), mean and contrast, the sky luminance (0.3–1), the goal height and
the clear radius (1.5–3 m) are all drawn per world. Nothing but the ground enters the clear ball around
the goal, and the flight box lies inside that ball.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence

import numpy as np

from . import textures as tx
from .primitives import MeshBuilder, Part, blob, box, cylinder, disc_ground, distance_to, quad
from .world import World, register_world

__all__ = ["KINDS", "WorldCollection", "random_world", "random_world_collection"]

KINDS = ("field", "clutter", "room")
_KIND_PROBS = (0.35, 0.4, 0.25)
_GENERATORS: tuple[Callable[..., np.ndarray], ...] = (
    tx.bark,
    tx.leaves,
    tx.grass,
    tx.gravel,
    tx.bricks,
    tx.siding,
    tx.roof_tiles,
)


def _palette(builder: MeshBuilder, rng: np.random.Generator, n: int = 5) -> list[int]:
    """``n`` textures from random generators with random mean (0.2–0.7) and RMS contrast (0.2–0.5)."""
    ids = []
    for k in range(n):
        generator = _GENERATORS[int(rng.integers(len(_GENERATORS)))]
        image = tx.normalize_contrast(generator(rng), rng.uniform(0.2, 0.7), rng.uniform(0.2, 0.5))
        ids.append(builder.texture(f"palette{k}", image))
    return ids


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _random_shape(rng: np.random.Generator, tile: float) -> tuple[Part, float, float]:
    """(part at the origin, horizontal radius, lift range) for a random box, cylinder or blob."""
    shape = rng.choice(["box", "cylinder", "blob"])
    if shape == "box":
        size = np.array([_log_uniform(rng, 0.2, hi) for hi in (4.0, 4.0, 6.0)])
        return box(size, tile), 0.5 * float(np.hypot(size[0], size[1])), 0.0
    if shape == "cylinder":
        radius, height = _log_uniform(rng, 0.08, 1.0), _log_uniform(rng, 0.5, 8.0)
        part = cylinder(radius, radius * rng.uniform(0.5, 1.0), height, tile, segments=14, rings=3, caps=True)
        return part, radius, 0.0
    radii = np.array([_log_uniform(rng, 0.2, 2.5) for _ in range(3)])
    part = blob(radii, rng, tile, subdivisions=int(rng.integers(1, 3)), roughness=rng.uniform(0.05, 0.3))
    return part, 1.3 * float(radii[:2].max()), 6.0  # blobs may float: nearness overhead, not just around


def _place_objects(
    builder: MeshBuilder,
    rng: np.random.Generator,
    palette: list[int],
    goal: np.ndarray,
    clear: float,
    count: int,
    distance: tuple[float, float],
    inside: np.ndarray | None = None,
) -> None:
    """Drop ``count`` random shapes at gap ``distance`` (m, log-uniform) from the clear ball's edge.

    ``inside`` (2, 2) x/y bounds keep objects within a room; a shape that would enter the clear ball or
    leave the room is redrawn (a few tries, then skipped).
    """
    for _ in range(count):
        for _attempt in range(6):
            tile = rng.uniform(0.3, 2.0)
            part, radius, lift = _random_shape(rng, tile)
            d = clear + radius + _log_uniform(rng, *distance)
            a = rng.uniform(0, 2 * np.pi)
            offset = goal + np.array([d * np.cos(a), d * np.sin(a), 0.0])
            offset[2] = rng.uniform(0.0, lift) if rng.random() < 0.3 else 0.0
            part = part.moved(offset, rng.uniform(0, 2 * np.pi))
            if inside is not None and not _within(part, inside):
                continue
            if distance_to(part, goal) >= clear:
                texture = palette[int(rng.integers(len(palette)))]
                builder.add(part, texture, rng.uniform(0.5, 1.0), kind="object")
                break


def _within(part: Part, bounds: np.ndarray) -> bool:
    xy = part.vertices[:, :2]
    return bool(np.all(xy >= bounds[0] + 0.05) and np.all(xy <= bounds[1] - 0.05))


def _add_room(
    builder: MeshBuilder, rng: np.random.Generator, palette: list[int], goal: np.ndarray, clear: float
) -> np.ndarray:
    """Walls (and usually a ceiling) ≥ clear + 0.3 m from the goal; returns the x/y bounds (2, 2)."""
    lo = goal[:2] - [rng.uniform(clear + 0.3, 7.0) for _ in range(2)]
    hi = goal[:2] + [rng.uniform(clear + 0.3, 7.0) for _ in range(2)]
    height = max(goal[2] + clear + 0.3, rng.uniform(2.5, 5.0))
    wall_tex, tile = palette[int(rng.integers(len(palette)))], rng.uniform(0.5, 2.0)
    corners = [
        np.array([lo[0], lo[1], 0]),
        np.array([hi[0], lo[1], 0]),
        np.array([hi[0], hi[1], 0]),
        np.array([lo[0], hi[1], 0]),
    ]
    with builder.object("room"):
        for a, b in zip(corners, corners[1:] + corners[:1]):
            builder.add(quad(a, b - a, [0.0, 0.0, height], tile), wall_tex, rng.uniform(0.6, 1.0))
        if rng.random() < 0.7:  # the rest are open courtyards: sky straight up
            ceiling = quad([lo[0], lo[1], height], [hi[0] - lo[0], 0, 0], [0, hi[1] - lo[1], 0], tile)
            builder.add(ceiling, palette[int(rng.integers(len(palette)))], rng.uniform(0.5, 1.0))
    return np.array([lo, hi])


def random_world(seed: int = 0, kind: str = "mixed") -> World:
    """A random world of layout ``kind`` ("field", "clutter", "room", or "mixed" = drawn by seed)."""
    if kind not in (*KINDS, "mixed"):
        raise ValueError(f"unknown random world kind {kind!r}; choose from {', '.join((*KINDS, 'mixed'))}")
    rng = np.random.default_rng([seed, 0x52])
    layout = str(rng.choice(KINDS, p=_KIND_PROBS)) if kind == "mixed" else kind
    builder = MeshBuilder()
    palette = _palette(builder, rng)
    goal = np.array([0.0, 0.0, rng.uniform(0.6, 2.0)])
    clear = rng.uniform(1.5, 3.0)
    ground = disc_ground(60.0, rng.uniform(0.5, 2.0), rings=20, segments=48)
    lum = tx.macro_variation(ground.vertices[:, :2], rng, (2.0, 25.0), rng.uniform(0.3, 0.7), 1.0)
    builder.add(ground, palette[0], lum, kind="ground")
    if layout == "field":
        _place_objects(builder, rng, palette, goal, clear, int(rng.integers(8, 26)), (5.0, 30.0))
    elif layout == "clutter":
        _place_objects(builder, rng, palette, goal, clear, int(rng.integers(30, 71)), (0.5, 12.0))
    else:
        bounds = _add_room(builder, rng, palette, goal, clear)
        _place_objects(builder, rng, palette, goal, clear, int(rng.integers(4, 16)), (0.3, 6.0), bounds)
    half = 0.9 * clear / np.sqrt(3.0)  # the whole box fits in the clear ball
    lo = goal - [half, half, min(half, goal[2] - 0.2)]
    flight_box = np.array([lo, goal + half])
    return builder.build(f"random_{layout}_{seed}", rng.uniform(0.3, 1.0), goal, flight_box)


@register_world("random")
def _registered_random(seed: int = 0, kind: str = "mixed") -> World:
    return random_world(seed, kind)


class WorldCollection(Sequence):
    """``size`` random worlds drawn lazily from one seed; item i is always the same world.

    Worlds are built on first access and the most recent ``cache_size`` are kept (a world is a few MB).
    """

    def __init__(self, seed: int = 0, size: int = 16, kind: str = "mixed", cache_size: int = 8) -> None:
        self.seed, self.size, self.kind, self.cache_size = seed, size, kind, cache_size
        states = np.random.SeedSequence(seed).generate_state(size, dtype=np.uint32)
        self.seeds = tuple(int(s) for s in states)  # independent per-world seeds
        self._cache: OrderedDict[int, World] = OrderedDict()

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, index: int | slice) -> World | list[World]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(self.size))]
        if not -self.size <= index < self.size:
            raise IndexError(f"world index {index} out of range for a collection of {self.size}")
        index %= self.size
        world = self._cache.get(index)
        if world is None:
            world = random_world(self.seeds[index], self.kind)
            if self.cache_size > 0:
                self._cache[index] = world
                while len(self._cache) > self.cache_size:
                    self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(index)
        return world

    def sample(self, rng: np.random.Generator) -> World:
        """A uniformly drawn world of the collection."""
        return self[int(rng.integers(self.size))]


def random_world_collection(n: int, seed: int = 0, kind: str = "mixed") -> list[World]:
    """The first ``n`` worlds of ``WorldCollection(seed, n, kind)``, built now."""
    return list(WorldCollection(seed, n, kind, cache_size=0)[:n]) if n else []
