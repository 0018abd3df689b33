"""ppm-cl: progressive photon mapping on OpenCL that tells you how wrong the image still is.

The data flows one way, one module a step:
scene file (:mod:`.scene.format`) -> device buffers (:mod:`.scene.buffers`, :mod:`.scene.bvh`)
-> eye pass, photon pass, grid, gather (:mod:`.passes`, ``cl/``) -> progressive statistics
(:mod:`.progressive`) -> error bound (:mod:`.estimate`) -> image and log (:mod:`.film`),
one pass at a time by :class:`.render.Renderer`, looped, logged, checkpointed and written by
:mod:`.run` (:mod:`.outputs`, :mod:`.checkpoint`), with every option defined once in :mod:`.options`.
"""
__version__ = "0.1.0"

from .device import open_device  # noqa: E402,F401
from .intersect import intersect  # noqa: E402,F401
from .errors import PpmClError  # noqa: E402,F401
from .options import RenderOptions  # noqa: E402,F401
from .render import Renderer  # noqa: E402,F401
from .run import RenderResult, render, resume  # noqa: E402,F401
from .scene.format import SceneError, load_scene  # noqa: E402,F401
