"""Worlds for the simulated eye: procedural forest, house and random layouts, and loading any mesh file.

``get_world("forest", seed=0)`` builds a registered world; ``load_world(path)`` turns a mesh file into a
:class:`World`. See ``world.py`` for the record the renderer consumes.
"""

from . import textures
from .configured import world_from_config
from .forest import make_forest
from .house import make_house
from .mesh_loader import NoLuminanceError, WorldLoadError, load_world
from .random_worlds import WorldCollection, random_world, random_world_collection
from .world import SceneObject, World, available_worlds, get_world, register_world, sample_texture

__all__ = [
    "NoLuminanceError",
    "SceneObject",
    "World",
    "WorldCollection",
    "WorldLoadError",
    "available_worlds",
    "get_world",
    "load_world",
    "make_forest",
    "make_house",
    "random_world",
    "random_world_collection",
    "register_world",
    "sample_texture",
    "textures",
    "world_from_config",
]
