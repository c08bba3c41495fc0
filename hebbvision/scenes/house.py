"""The artificial world: a house with windows, a door and a pitched roof, a garden around, open behind.

Layout (world frame, metres): the goal is at (0, 0, 1.5) with the identity attitude, looking along +X
at the main facade, the plane x = 5 (so 5 m away). The house spans x ∈ [5, 13], y ∈ [−5, 5]; its
ridge runs along y. A hedge runs along y = −9, a picket fence along y = +10, a shed and a parked car
stand to the front sides, a few trees behind; the half-space behind the goal (x < −4) is open lawn,
unlike the forest, which surrounds its goal.
"""

from __future__ import annotations

import numpy as np

from . import textures as tx
from .forest import add_tree, forest_textures
from .primitives import MeshBuilder, Part, box, box_project, disc_ground, quad
from .world import World, register_world

__all__ = ["make_house"]

FRONT_X = 5.0  # m, main facade plane
DEPTH, WIDTH, STOREY = 8.0, 10.0, 3.0  # m
ROOF_RISE = 4.8  # m, ridge above the eaves: a 50° roof, steep enough to be seen from the goal
Z = np.array([0.0, 0.0, 1.0])


def _wall_frames() -> list[tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
    """(origin, along-wall unit, outward normal, length) of the walls, counter-clockwise from the front."""
    x0, x1, y0, y1 = FRONT_X, FRONT_X + DEPTH, -WIDTH / 2, WIDTH / 2
    return [
        (np.array([x0, y0, 0.0]), np.array([0.0, 1.0, 0.0]), np.array([-1.0, 0.0, 0.0]), WIDTH),
        (np.array([x0, y1, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]), DEPTH),
        (np.array([x1, y1, 0.0]), np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]), WIDTH),
        (np.array([x1, y0, 0.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0]), DEPTH),
    ]


def _on_wall(
    frame: tuple, s: float, z: float, width: float, height: float, offset: float, tile: float = 1.0
) -> Part:
    """Rectangle on a wall: from along-wall s and height z, ``offset`` m out of the wall plane."""
    origin, along, normal, _ = frame
    return quad(origin + s * along + z * Z + offset * normal, width * along, height * Z, tile)


def _add_window(builder: MeshBuilder, frame, s: float, z: float, rng: np.random.Generator) -> None:
    """A 1.2 × 1.4 m window: bright frame, dark glass with a faint reflection gradient, a bright cross."""
    w, h, f = 1.2, 1.4, 0.08
    with builder.object("window"):
        builder.add(_on_wall(frame, s - f, z - f, w + 2 * f, h + 2 * f, 0.02), -1, 0.92)
        reflection = rng.uniform(0.04, 0.22, size=4)  # sky/ground reflected in the pane: per-corner shade
        builder.add(_on_wall(frame, s, z, w, h, 0.04), -1, reflection)
        builder.add(_on_wall(frame, s + w / 2 - 0.03, z, 0.06, h, 0.05), -1, 0.9)
        builder.add(_on_wall(frame, s, z + 0.6 * h, w, 0.06, 0.05), -1, 0.9)


def _add_walls(
    builder: MeshBuilder, rng: np.random.Generator, storeys: int, wall_tex: int, tile: float
) -> None:
    """Walls with a dark plinth, gables on the side walls, windows on every storey, a door in front."""
    height = storeys * STOREY
    roof_rise = ROOF_RISE
    plinth = builder.texture("gravel", tx.gravel(rng))
    for k, frame in enumerate(_wall_frames()):
        origin, along, _, length = frame
        builder.add(_on_wall(frame, 0.0, 0.0, length, height, 0.0, tile), wall_tex, kind="wall")
        builder.add(_on_wall(frame, -0.05, 0.0, length + 0.1, 0.45, 0.03, 1.0), plinth, 0.45, kind="plinth")
        if k % 2 == 1:  # side walls carry the gables
            apex = origin + length / 2 * along + (height + roof_rise) * Z
            corners = np.stack([origin + height * Z, origin + length * along + height * Z, apex])
            builder.add(box_project(corners, np.array([[0, 1, 2]]), tile), wall_tex, kind="gable")
        n_windows = max(1, int(length // 2.6))
        for storey in range(storeys):
            for i in range(n_windows):
                centre = (i + 0.5) * length / n_windows
                if k == 0 and storey == 0 and i == n_windows // 2:
                    _add_door(builder, frame, centre, plinth)
                else:
                    _add_window(builder, frame, centre - 0.6, storey * STOREY + 0.9, rng)


def _add_door(builder: MeshBuilder, frame, centre: float, texture: int) -> None:
    """A 1.0 × 2.1 m dark door in a bright frame with a small bright handle."""
    with builder.object("door"):
        builder.add(_on_wall(frame, centre - 0.6, 0.0, 1.2, 2.2, 0.02), -1, 0.9)
        builder.add(_on_wall(frame, centre - 0.5, 0.0, 1.0, 2.1, 0.04, 0.5), texture, 0.4)
        builder.add(_on_wall(frame, centre + 0.3, 1.0, 0.1, 0.1, 0.06), -1, 0.95)


def _add_roof(builder: MeshBuilder, rng: np.random.Generator, storeys: int) -> None:
    """Two tiled roof planes with 0.5 m overhangs and a brick chimney."""
    tiles = builder.texture("roof_tiles", tx.roof_tiles(rng))
    eave, ridge_rise, over = storeys * STOREY, ROOF_RISE, 0.5
    x_ridge = FRONT_X + DEPTH / 2
    slope = ridge_rise / (DEPTH / 2)
    y0, y1 = -WIDTH / 2 - over, WIDTH / 2 + over
    for x_eave in (FRONT_X - over, FRONT_X + DEPTH + over):
        lower = np.array([x_eave, y0, eave - over * slope])
        upper = np.array([x_ridge, y0, eave + ridge_rise])
        edge_v = upper - lower
        # edge_v goes up the slope, so tile rows (v) stack from the eave to the ridge
        builder.add(quad(lower, np.array([0.0, y1 - y0, 0.0]), edge_v, 1.0), tiles, kind="roof")
    bricks = builder.texture("bricks", tx.bricks(rng))
    chimney = box(np.array([0.7, 0.7, 2.2]), 1.0).moved([x_ridge + 1.2, 2.5, eave + ridge_rise - 1.0])
    builder.add(chimney, bricks, 0.8, kind="chimney")


def _add_fence(builder: MeshBuilder, texture: int, y: float, x0: float, x1: float) -> None:
    """Picket fence along y: bright 10 cm pickets every 25 cm on two rails (structure at the 0.1 m scale)."""
    with builder.object("fence"):
        for x in np.arange(x0, x1, 0.25):
            builder.add(box(np.array([0.1, 0.03, 1.1]), 0.5).moved([x, y, 0.0]), texture, 0.95)
        for z in (0.3, 0.8):
            rail = box(np.array([x1 - x0, 0.04, 0.08]), 0.5).moved([(x0 + x1) / 2, y + 0.04, z])
            builder.add(rail, texture, 0.8)


def _add_garden(builder: MeshBuilder, rng: np.random.Generator) -> None:
    """Hedge, fence, shed, car and trees: near structure to the sides and behind the house."""
    tex = forest_textures(builder, rng)
    hedge = box(np.array([20.0, 0.9, 1.7]), 1.0).moved([6.0, -9.0, 0.0])
    builder.add(hedge, tex.leaves, 0.9, kind="hedge")
    _add_fence(builder, builder.texture("siding", tx.siding(rng)), 10.0, -2.0, 18.0)
    planks = builder.texture("planks", tx.siding(rng, boards=6))
    with builder.object("shed"):
        builder.add(box(np.array([2.5, 2.0, 2.2]), 1.2).moved([1.0, -6.5, 0.0]), planks, 0.7)
        builder.add(box(np.array([2.9, 2.4, 0.12]), 1.0).moved([1.0, -6.5, 2.2]), tex.rock, 0.5)
    paint = rng.uniform(0.3, 0.9)  # the car's colour, as a luminance
    with builder.object("car"):
        builder.add(box(np.array([4.4, 1.8, 0.8]), 1.0).moved([2.0, 6.5, 0.25]), tex.rock, paint)
        builder.add(box(np.array([2.4, 1.6, 0.55]), 1.0).moved([1.8, 6.5, 1.05]), -1, 0.12)
        builder.add(box(np.array([4.0, 1.85, 0.25]), 1.0).moved([2.0, 6.5, 0.0]), -1, 0.05)
    for x, y in ((17.0, 8.0), (19.0, -7.0), (-3.0, 15.0), (11.0, -14.0)):
        add_tree(builder, tex, rng, np.array([x, y]) + rng.normal(0, 0.5, 2), rng.uniform(10.0, 15.0))


@register_world("house")
def make_house(
    seed: int = 0, storeys: int = 2, facade: str | None = None, sky_luminance: float = 0.85
) -> World:
    """The house world (see module docstring); ``facade`` is "siding" or "bricks" (None: drawn by seed)."""
    if storeys not in (1, 2):
        raise ValueError(f"storeys must be 1 or 2, got {storeys}")
    rng = np.random.default_rng([seed, 0x40])
    builder = MeshBuilder()
    facade = facade or ("siding", "bricks")[int(rng.integers(2))]
    if facade not in ("siding", "bricks"):
        raise ValueError(f"facade must be 'siding' or 'bricks', got {facade!r}")
    wall_tex = builder.texture(facade, tx.siding(rng) if facade == "siding" else tx.bricks(rng))
    lawn = builder.texture("grass", tx.grass(rng))
    ground = disc_ground(80.0, 1.0, rings=24, segments=64)
    builder.add(ground, lawn, tx.macro_variation(ground.vertices[:, :2], rng, (3.0, 25.0)), kind="ground")
    path = quad([-3.0, -0.7, 0.01], [FRONT_X + 3.0, 0.0, 0.0], [0.0, 1.4, 0.0], 1.0)
    builder.add(path, builder.texture("gravel", tx.gravel(rng)), 0.9, kind="ground")
    _add_walls(builder, rng, storeys, wall_tex, 1.6 if facade == "siding" else 1.0)
    _add_roof(builder, rng, storeys)
    _add_garden(builder, rng)
    goal = np.array([0.0, 0.0, 1.5])
    half = np.array([2.0, 2.0, 1.0])  # ≥ 3 m from the facade, 0.5–2.5 m above the lawn
    flight_box = np.array([goal - half, goal + half])
    return builder.build("house", sky_luminance, goal, flight_box)
