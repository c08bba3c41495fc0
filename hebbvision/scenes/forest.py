"""The natural world: a forest of 10–15 m trees around a small clearing, with bushes and rocks nearby.

Trees are denser near the goal (radial distance drawn uniformly, so area density ∝ 1/r), which makes the
forest "omnidirectionally near": trunks, bushes and rocks at 3–20 m in every direction, crowns overhead,
bright sky through the gaps. The clearing is a ball of radius ``clearing`` around the goal that no
object's triangles enter (only the ground is closer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures as tx
from .primitives import MeshBuilder, Part, blob, cylinder, disc_ground, distance_to, merge_parts
from .world import World, register_world

__all__ = ["ForestTextures", "add_tree", "forest_textures", "make_forest", "tree_parts"]

BARK_TILE = 1.0  # m per bark repeat: furrows ~0.1 m, plates ~0.5 m
LEAF_TILE = 1.5  # m per foliage repeat: leaf clusters ~0.2–0.4 m
GROUND_TILE = 1.0  # m per ground repeat


@dataclass(frozen=True)
class ForestTextures:
    """Texture indices inside a :class:`MeshBuilder`."""

    bark: int
    leaves: int
    ground: int
    rock: int


def forest_textures(builder: MeshBuilder, rng: np.random.Generator) -> ForestTextures:
    """Register the forest's textures (seeded by ``rng``) and return their indices."""
    return ForestTextures(
        bark=builder.texture("bark", tx.bark(rng)),
        leaves=builder.texture("leaves", tx.leaves(rng)),
        ground=builder.texture("forest_floor", tx.grass(rng)),
        rock=builder.texture("rock", tx.gravel(rng)),
    )


def tree_parts(
    rng: np.random.Generator, height: float, trunk_radius: float, detail: int = 2
) -> tuple[Part, Part]:
    """(trunk, crown) of a tree standing at the origin whose crown top is exactly at ``height``.

    detail 2 → icosphere subdivision 2 (320 faces per blob), 1 → 80 faces, for far trees.
    """
    crown_base = height * rng.uniform(0.35, 0.5)
    crown_radius = rng.uniform(2.0, 4.0) * (height / 12.5)
    half_height = (height - crown_base) / 2.0
    centre_z = crown_base + half_height
    blobs = [blob([crown_radius, crown_radius, half_height], rng, LEAF_TILE, detail).moved([0, 0, centre_z])]
    for _ in range(rng.integers(2, 5)):
        radii = np.array([1, 1, 0.8]) * crown_radius * rng.uniform(0.45, 0.7)
        offset_angle = rng.uniform(0, 2 * np.pi)
        offset = crown_radius * rng.uniform(0.4, 0.7) * np.array([np.cos(offset_angle), np.sin(offset_angle)])
        z = rng.uniform(crown_base + radii[2], height - radii[2] * 0.5)
        blobs.append(blob(radii, rng, LEAF_TILE, detail).moved([offset[0], offset[1], z]))
    crown = merge_parts(blobs)
    # rescale vertically about the crown base so the lumpy top lands exactly on the drawn height
    z = crown.vertices[:, 2]
    z_top = z.max()
    crown.vertices[:, 2] = crown_base + (z - crown_base) * (height - crown_base) / (z_top - crown_base)
    trunk_top = crown_base + 0.6 * (height - crown_base)  # well inside the crown: no floating crowns
    segments = 16 if detail >= 2 else 10
    trunk = cylinder(trunk_radius, 0.45 * trunk_radius, trunk_top, BARK_TILE, segments=segments, rings=4)
    return trunk, crown


def add_tree(
    builder: MeshBuilder,
    tex: ForestTextures,
    rng: np.random.Generator,
    position: np.ndarray,
    height: float,
    detail: int = 2,
    avoid: tuple[np.ndarray, float] | None = None,
    kind: str = "tree",
) -> bool:
    """Add a tree (object ``kind``) at ``position`` (2,); with ``avoid=(point, r)`` skip it if within r.

    Returns whether the tree was added.
    """
    # 10–15 m trees get 0.15–0.5 m trunks; saplings thinner ones
    trunk_radius = float(np.clip(0.15 + 0.35 * (height - 10.0) / 5.0 + rng.normal(0, 0.05), 0.15, 0.5))
    trunk_radius = trunk_radius if height >= 10.0 else 0.02 * height
    trunk, crown = tree_parts(rng, height, trunk_radius, detail)
    offset = np.array([position[0], position[1], 0.0])
    yaw = rng.uniform(0, 2 * np.pi)
    trunk, crown = trunk.moved(offset, yaw), crown.moved(offset, yaw)
    if avoid is not None and min(distance_to(trunk, avoid[0]), distance_to(crown, avoid[0])) < avoid[1]:
        return False
    shade = rng.uniform(0.7, 1.0)  # trees differ in overall brightness, as real ones do
    with builder.object(kind):
        builder.add(trunk, tex.bark, shade)
        builder.add(crown, tex.leaves, shade * tx.macro_variation(crown.vertices, rng, (1.0, 6.0), 0.6, 1.0))
    return True


def _sample_positions(
    rng: np.random.Generator, n: int, r_min: float, r_max: float, spacing: float
) -> list[np.ndarray]:
    """Up to ``n`` (2,) positions in the annulus [r_min, r_max], pairwise ≥ spacing apart (dart throwing).

    r = r_min + (r_max − r_min)·U^1.5 crowds trees toward the clearing, so ~40 % stand within 20 m.
    """
    positions: list[np.ndarray] = []
    for _ in range(50 * n):
        if len(positions) == n:
            break
        r, a = r_min + (r_max - r_min) * rng.uniform() ** 1.5, rng.uniform(0, 2 * np.pi)
        p = np.array([r * np.cos(a), r * np.sin(a)])
        if all(np.linalg.norm(p - q) >= spacing for q in positions):
            positions.append(p)
    return positions


def _add_small_things(
    builder: MeshBuilder,
    tex: ForestTextures,
    rng: np.random.Generator,
    goal: np.ndarray,
    clearing: float,
    n_saplings: int,
    n_bushes: int,
) -> None:
    """Saplings, bushes and rocks at 4–18 m: near structure below the crowns, at the fly's height."""
    for _ in range(n_saplings):
        r, a = rng.uniform(clearing + 1.0, 18.0), rng.uniform(0, 2 * np.pi)
        height = rng.uniform(2.5, 5.0)  # crowns from ~1–2.5 m up: foliage at eye level
        add_tree(
            builder, tex, rng, r * np.array([np.cos(a), np.sin(a)]), height, 1, (goal, clearing), "sapling"
        )
    kinds = (
        ("bush", n_bushes, (0.5, 1.5), 0.7, tex.leaves),
        ("rock", n_bushes // 2, (0.2, 0.8), 0.5, tex.rock),
    )
    for kind, count, size, squash, texture in kinds:
        for _ in range(count):
            r, a, s = rng.uniform(clearing + 0.5, 18.0), rng.uniform(0, 2 * np.pi), rng.uniform(*size)
            part = blob(np.array([s, s * rng.uniform(0.7, 1.3), s * squash]), rng, 0.5, 1, roughness=0.25)
            part = part.moved([r * np.cos(a), r * np.sin(a), 0.2 * s], rng.uniform(0, 2 * np.pi))
            if distance_to(part, goal) >= clearing:
                builder.add(part, texture, rng.uniform(0.6, 1.0), kind=kind)


@register_world("forest")
def make_forest(
    seed: int = 0,
    n_trees: int = 60,
    n_saplings: int = 16,
    n_bushes: int = 28,
    radius: float = 80.0,
    clearing: float = 3.5,
    goal_height: float = 1.0,
    sky_luminance: float = 0.9,
) -> World:
    """The forest: ``n_trees`` 10–15 m trees within ``radius`` m around a clearing at the goal.

    The goal is (0, 0, goal_height); ``n_saplings`` 2.5–5 m saplings, ``n_bushes`` bushes and half as many
    rocks stand within 18 m; nothing but the ground comes within ``clearing`` m of the goal.
    """
    rng = np.random.default_rng([seed, 0xF0])
    builder = MeshBuilder()
    tex = forest_textures(builder, rng)
    goal = np.array([0.0, 0.0, goal_height])
    ground = disc_ground(radius, GROUND_TILE, rings=24, segments=64)
    patches = tx.macro_variation(ground.vertices[:, :2], rng, (3.0, 25.0))
    builder.add(ground, tex.ground, patches, kind="ground")
    planted = 0
    for position in _sample_positions(rng, 3 * n_trees, clearing + 1.0, 0.75 * radius, 3.0):
        detail = 2 if np.linalg.norm(position) < 25.0 else 1
        planted += add_tree(builder, tex, rng, position, rng.uniform(10.0, 15.0), detail, (goal, clearing))
        if planted == n_trees:
            break
    _add_small_things(builder, tex, rng, goal, clearing, n_saplings, n_bushes)
    half = min(2.0, clearing / np.sqrt(3.0) * 0.95)
    flight_box = np.array([goal - [half, half, min(half, goal_height - 0.3)], goal + half])
    return builder.build("forest", sky_luminance, goal, flight_box)
