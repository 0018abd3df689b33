"""Scenes: the TOML format (:mod:`.format`), primitives and meshes (:mod:`.geometry`), the BVH
(:mod:`.bvh`) and device buffers (:mod:`.buffers`). Exporters to reference renderers live in
:mod:`ppm_cl.validation`."""
from .types import AreaLight, Camera, Material, PointLight, Scene, SpotLight  # noqa: F401
