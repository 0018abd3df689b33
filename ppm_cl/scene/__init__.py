"""Scenes: the TOML format (:mod:`.format`), primitives and meshes (:mod:`.geometry`), the BVH
(:mod:`.bvh`), device buffers (:mod:`.buffers`) and the export to Radiance (:mod:`.radiance`,
:func:`to_radiance`). The Mitsuba exporter and the programs that run the reference renderers live
in :mod:`ppm_cl.validation`."""
from .types import AreaLight, Camera, Material, PointLight, Scene, SpotLight  # noqa: F401
from .radiance import to_radiance  # noqa: F401,E402
