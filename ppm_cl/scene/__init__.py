"""Scenes: the TOML format (:mod:`.format`), primitives and meshes (:mod:`.geometry`), the BVH
(:mod:`.bvh`), device buffers (:mod:`.buffers`) and the Mitsuba 3 exporter (:mod:`.mitsuba`)."""
from .mitsuba import to_mitsuba  # noqa: F401
from .types import AreaLight, Camera, Material, PointLight, Scene, SpotLight  # noqa: F401
