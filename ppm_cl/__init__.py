"""ppm-cl: progressive photon mapping on OpenCL that tells you how wrong the image still is.

The data flows one way, one module a step:
scene file (:mod:`.scene.format`) -> device buffers (:mod:`.scene.buffers`, :mod:`.scene.bvh`)
-> eye pass, photon pass, grid, gather (:mod:`.passes`, ``cl/``) -> progressive statistics
(:mod:`.progressive`) -> error bound (:mod:`.estimate`) -> image and log (:mod:`.film`),
driven by the loop in :mod:`.render`.
"""
__version__ = "0.1.0"

from .device import open_device  # noqa: E402,F401
from .intersect import intersect  # noqa: E402,F401
from .render import Renderer, RenderOptions, RenderResult, render  # noqa: E402,F401
from .scene.format import SceneError, load_scene  # noqa: E402,F401
