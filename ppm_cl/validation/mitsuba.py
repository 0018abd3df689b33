"""Export a :class:`~ppm_cl.scene.types.Scene` to a Mitsuba 3 scene dictionary (for references).

``to_mitsuba(scene)`` returns the dict that ``mitsuba.load_dict`` takes. It needs the optional
``mitsuba`` package (``pip install .[reference]``) and a variant; it sets ``scalar_rgb`` if none is
set (``variant=`` picks another; the triangle meshes are built as ``mitsuba.Mesh`` objects of the
current variant, so load the dict under the same variant).

What maps to what, and where the two renderers differ:

* **Camera**: ``perspective``, ``fov`` = our vertical field of view with ``fov_axis = 'y'``,
  ``to_world = look_at(position, look_at, up)``, the same resolution, and a ``box``
  reconstruction filter (a sample counts in exactly the pixel it falls in, so a pixel is the
  average over its area: what ``--mode sppm`` converges to). Mitsuba's look-at puts the image's
  +x along ``forward x up`` as ``Camera.frame()`` does; ``tests/test_mitsuba.py`` checks it on
  the Cornell box (the red wall on the left in both).
* **Triangles**: one ``mitsuba.Mesh`` per material (face normals, winding kept: Mitsuba's face
  normal is ``(v1 - v0) x (v2 - v0)`` like ours). A scene with shading normals (mirror or glass
  meshes with ``normals = "file"`` or ``"smooth"``) is refused: the export is flat. **Spheres**: ``sphere`` shapes.
* **Materials**: ``diffuse`` -> ``twosided(diffuse)`` (ours reflect on both sides; Mitsuba's
  ``diffuse`` is one-sided); ``mirror`` -> ``twosided(conductor, material='none',
  specular_reflectance=reflectance)`` (a perfect mirror scaled by the reflectance, no Fresnel);
  ``glass`` -> ``dielectric`` with ``int_ior = ior``, ``ext_ior = 1`` and
  ``specular_transmittance = tint`` (both scale radiance by eta^2 across the interface).
* **Lights**: ``point`` -> ``point`` (intensity in W/sr in both); area lights -> their triangles
  as a mesh with an ``area`` emitter of the same radiance (one-sided, toward the winding normal,
  as ours) and the lamp's own albedo as a two-sided diffuse BSDF; ``spot`` -> ``spot`` **only
  without falloff**: ours is ``I cos^n(theta)`` inside a hard cone, Mitsuba's is constant inside
  ``beam_width`` and falls linearly in angle to 0 at ``cutoff_angle``. With ``falloff = 0`` the
  two agree (``beam_width = cutoff_angle = cone_angle``); with ``falloff > 0`` no Mitsuba spot
  matches, so :func:`to_mitsuba` raises unless ``approximate_spots=True`` (then the linear ramp
  is fitted to run from the half-intensity angle of ``cos^n`` to the cone, with a warning: do not
  use such a reference for per-pixel comparisons).
* **Integrator**: ``path`` with ``max_depth`` (default -1: unbounded, Russian roulette from depth
  ``rr_depth``) and ``hide_emitters = False``.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from ..constants import LUMINANCE_WEIGHTS
from ..scene.types import AreaLight, LuminaireLight, PointLight, Scene, SpotLight


def _mi(variant: str | None):
    try:
        import mitsuba as mi
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError("the reference extra is not installed: pip install .[reference]") from err
    if variant is not None:
        if mi.variant() != variant:
            mi.set_variant(variant)
    elif mi.variant() is None:
        mi.set_variant("scalar_rgb")
    return mi


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in np.asarray(c, float).reshape(3)]}


def _bsdf(mat) -> dict:
    if mat.kind == "diffuse":
        return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _rgb(mat.color)}}
    if mat.kind == "mirror":
        return {"type": "twosided", "bsdf": {"type": "conductor", "material": "none",
                                             "specular_reflectance": _rgb(mat.color)}}
    if mat.kind == "glass":
        return {"type": "dielectric", "int_ior": float(mat.ior), "ext_ior": 1.0,
                "specular_transmittance": _rgb(mat.color)}
    raise ValueError(f"material {mat.name!r}: kind {mat.kind!r} has no Mitsuba equivalent")


def _mesh(mi, name: str, tris: np.ndarray, bsdf: dict, emitter: dict | None = None):
    """A Mitsuba mesh of the (K, 3, 3) triangles with unshared vertices (flat, face normals)."""
    tris = np.asarray(tris, np.float32).reshape(-1, 3, 3)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    props["face_normals"] = True
    m = mi.Mesh(name, 3 * len(tris), len(tris), props=props, has_vertex_normals=False)
    p = mi.traverse(m)
    vp, fc = p["vertex_positions"], p["faces"]
    p["vertex_positions"] = type(vp)(tris.reshape(-1))
    p["faces"] = type(fc)(np.arange(3 * len(tris), dtype=np.uint32))
    p.update()
    return m


def _spot(light: SpotLight, approximate: bool) -> dict:
    cone = float(light.cone_angle)
    d = np.asarray(light.direction, float)
    pos = np.asarray(light.position, float)
    if light.falloff == 0:
        beam = cone
    elif approximate:
        half = math.degrees(math.acos(0.5 ** (1.0 / light.falloff)))   # cos^n(theta) = 1/2
        beam = min(half, cone)
        warnings.warn(f"spot light falloff {light.falloff}: Mitsuba's linear falloff only approximates "
                      f"cos^n (beam_width {beam:.2f} deg, cutoff {cone:.2f} deg)", stacklevel=3)
    else:
        raise ValueError(f"spot light with falloff {light.falloff}: Mitsuba's spot falls off linearly in "
                         "angle, not as cos^n; pass approximate_spots=True to fit it anyway")
    mi = _mi(None)
    up = [0.0, 1.0, 0.0] if abs(d[1]) < 0.9 else [1.0, 0.0, 0.0]
    return {"type": "spot", "intensity": _rgb(light.intensity), "cutoff_angle": cone,
            "beam_width": beam,
            "to_world": mi.ScalarTransform4f().look_at(origin=pos.tolist(), target=(pos + d).tolist(), up=up)}


def to_mitsuba(scene: Scene, spp: int = 64, seed: int = 0, max_depth: int = -1, rr_depth: int = 5,
               variant: str | None = None, approximate_spots: bool = False) -> dict:
    """The Mitsuba 3 scene dict of ``scene`` (see the module docstring for the mapping)."""
    if getattr(scene, "n_smooth", 0):
        raise ValueError(f"{scene.n_smooth} triangles have shading normals (a mesh with normals = \"file\" or "
                         "\"smooth\"): the export writes flat triangles only, so the reference would differ")
    mi = _mi(variant)
    cam = scene.camera
    out: dict = {"type": "scene"}
    out["integrator"] = {"type": "path", "max_depth": int(max_depth), "rr_depth": int(rr_depth),
                         "hide_emitters": False}
    out["sensor"] = {
        "type": "perspective", "fov": float(cam.fov_y), "fov_axis": "y",
        "near_clip": 1e-3, "far_clip": 1e6,
        "to_world": mi.ScalarTransform4f().look_at(origin=np.asarray(cam.position, float).tolist(),
                                                   target=np.asarray(cam.look_at, float).tolist(),
                                                   up=np.asarray(cam.up, float).tolist()),
        "film": {"type": "hdrfilm", "width": int(cam.width), "height": int(cam.height),
                 "rfilter": {"type": "box"}, "pixel_format": "rgb", "component_format": "float32"},
        "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)},
    }
    # area-light triangles are in tri_verts too (material __light_<i>): emit them with the light
    light_mats = {}
    for i, light in enumerate(scene.lights):
        if isinstance(light, AreaLight):
            light_mats[f"__light_{i}"] = light
    tv = np.asarray(scene.tri_verts, float).reshape(-1, 3, 3)
    tm = np.asarray(scene.tri_mat, int)
    for k, mat in enumerate(scene.materials):
        sel = tm == k
        if not sel.any():
            continue
        emitter = None
        if mat.name in light_mats:
            emitter = {"type": "area", "radiance": _rgb(light_mats[mat.name].radiance)}
        elif np.any(np.asarray(mat.emission) > 0):
            emitter = {"type": "area", "radiance": _rgb(mat.emission)}
        out[f"mesh_{k}"] = _mesh(mi, f"mesh_{k}_{mat.name}", tv[sel], _bsdf(mat), emitter)
    for j, (s, k) in enumerate(zip(np.asarray(scene.spheres, float).reshape(-1, 4), np.asarray(scene.sphere_mat, int))):
        out[f"sphere_{j}"] = {"type": "sphere", "center": s[:3].tolist(), "radius": float(s[3]),
                              "bsdf": _bsdf(scene.materials[k])}
    for i, light in enumerate(scene.lights):
        if isinstance(light, PointLight):
            out[f"light_{i}"] = {"type": "point", "position": np.asarray(light.position, float).tolist(),
                                 "intensity": _rgb(light.intensity)}
        elif isinstance(light, SpotLight):
            out[f"light_{i}"] = _spot(light, approximate_spots)
        elif isinstance(light, AreaLight):
            pass   # emitted by its mesh above
        elif isinstance(light, LuminaireLight):
            raise ValueError(f"{scene.path}: light {i} is a measured luminaire ({light.file}): Mitsuba 3 has "
                             f"no goniometric emitter to export it to")
        else:
            raise TypeError(f"unknown light {light!r}")
    return out


# --- references -------------------------------------------------------------------------------
_PROBE = ("import mitsuba as mi; mi.set_variant('{v}'); "
          "s = mi.load_dict(mi.cornell_box()); s.sensors()[0].film(); "
          "import numpy as np; print(float(np.array(mi.render(s, spp=1)).mean()))")


def usable_variant(preferred: str = "auto", timeout: float = 180.0) -> str:
    """The variant to render with. ``auto``: ``llvm_ad_rgb`` if a tiny render works in a child
    process (a broken libLLVM aborts the whole process with ``LLVM ERROR``, so it cannot be
    tried in this one), else ``scalar_rgb``. Any other name is returned as is."""
    if preferred != "auto":
        return preferred
    import subprocess
    import sys
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE.format(v="llvm_ad_rgb")], capture_output=True,
                           timeout=timeout, text=True)
        if r.returncode == 0:
            return "llvm_ad_rgb"
    except (subprocess.TimeoutExpired, OSError):
        pass
    return "scalar_rgb"


def render_reference(scene: Scene, spp: int = 1024, seeds: int = 8, variant: str | None = None,
                     max_depth: int = -1, seed0: int = 0, on_seed=None) -> dict:
    """Path-trace ``scene`` with Mitsuba as ``seeds`` independent renders of ``spp // seeds``
    samples per pixel each. Returns ``rgb`` (H, W, 3) their mean; ``stderr`` (H, W, 3) and
    ``stderr_Y`` (H, W) the standard error of that mean per pixel (sample standard deviation over
    the seeds / sqrt(seeds)): the reference's own noise; ``seconds`` (wall time of each seed's
    render, the scene load excluded) and the ``variant``. ``on_seed(k, seconds)`` is called after each."""
    import time

    if seeds < 2:
        raise ValueError("seeds must be >= 2 to estimate the reference's standard error")
    per = max(1, int(spp) // int(seeds))
    mi = _mi(variant)
    luma = np.array(LUMINANCE_WEIGHTS)
    acc = acc2 = accY2 = None
    times = []
    for k in range(int(seeds)):
        sc = mi.load_dict(to_mitsuba(scene, spp=per, seed=seed0 + k, max_depth=max_depth))
        t0 = time.perf_counter()
        img = np.array(mi.render(sc, spp=per, seed=seed0 + k), dtype=np.float64)[..., :3]
        times.append(time.perf_counter() - t0)
        Y = img @ luma
        if acc is None:
            acc, acc2, accY, accY2 = np.zeros_like(img), np.zeros_like(img), np.zeros_like(Y), np.zeros_like(Y)
        acc += img
        acc2 += img * img
        accY += Y
        accY2 += Y * Y
        if on_seed:
            on_seed(k, times[-1])
    n = float(seeds)
    mean = acc / n
    var = np.maximum(acc2 - n * mean * mean, 0.0) / (n - 1)
    meanY = accY / n
    varY = np.maximum(accY2 - n * meanY * meanY, 0.0) / (n - 1)
    return {"rgb": mean, "stderr": np.sqrt(var / n), "stderr_Y": np.sqrt(varY / n), "seconds": times,
            "variant": mi.variant(), "spp": per * int(seeds), "seeds": int(seeds), "spp_per_seed": per,
            "mitsuba_version": getattr(mi, "__version__", "?")}


__all__ = ["to_mitsuba", "render_reference", "usable_variant"]
