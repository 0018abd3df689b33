"""Export a :class:`~ppm_cl.scene.types.Scene` to Radiance (Greg Ward's lighting simulation system).

``to_radiance(scene, folder)`` writes ``folder/scene.rad`` (materials, geometry, lights), the files
it includes (luminaires from ``ies2rad``, meshes from ``obj2mesh``, ``ppmcl.cal``), one
``folder/<sensor>.pts`` per sensor (``rtrace -I`` input: ``x y z nx ny nz`` per line, in the order
ppm-cl reports the points), ``folder/view.vf`` (the camera, for ``rpict``) and, when Radiance's
``oconv`` is found, ``folder/scene.oct``. It returns a :class:`RadianceExport` that lists them and
says what does not map exactly (``notes``). :mod:`ppm_cl.validation.radiance` runs ``rtrace`` and
``mkpmap`` on the result. The binaries come from the ``pyradiance`` wheel (the ``test`` extra) or
from ``PATH``.

Units. Radiance, like ppm-cl, works in radiometric RGB: radiance in W/(m^2 sr), irradiance in
W/m^2, per channel. The same numbers go across unchanged. Both programs turn a radiometric value
into a photometric one with the same efficacy, 179 lm/W (Radiance's ``WHTEFFICACY``;
:data:`ppm_cl.photometry.LUMINOUS_EFFICACY`). Their luminance weights differ: ppm-cl's are Rec.
709's (0.2126, 0.7152, 0.0722), Radiance's (0.265, 0.670, 0.065). So lux = 179 (w . E_rgb). For a
grey irradiance (r = g = b) the weights do not matter, because both sets sum to 1. For a coloured
one the two programs' "lux" differ by up to a few per cent from the same RGB. Comparisons here
therefore apply **ppm-cl's** weights to Radiance's RGB irradiance, which compares the same physical
quantity. :func:`ppm_cl.validation.radiance.radiance_lux` gives both.

What maps to what, and where the two differ:

* **Diffuse** -> ``plastic`` with the albedo as colour, specularity 0 and roughness 0: a Lambertian
  reflector of that albedo, two-sided in both programs.
* **Mirror** -> ``metal`` with specularity 1 and roughness 0 (Radiance's ``mirror`` type makes
  virtual light sources and is meant for planar mirrors only). Radiance adds a Fresnel term to
  pure specular reflection, raising the reflectance towards 1 at grazing incidence, by
  ``(1 - rho) F(theta)``. ppm-cl's mirror is a constant ``rho``. With rho = 0.95 the difference is
  below 0.05 and matters only at grazing angles.
* **Glass** -> ``dielectric`` with the same index. Its colour is a transmission *per unit length*,
  while ppm-cl's tint is applied *per interface*. Only a clear glass (tint 1) maps exactly; any
  other tint is written as 1 and noted. Both programs apply Fresnel's equations.
* **Geometry**: triangles -> ``polygon`` (Radiance's normal follows the same right-hand rule as
  ppm-cl's winding normal). Mirror and glass meshes with shading normals -> an OBJ with the same
  corner normals, then ``obj2mesh`` -> ``mesh`` (Radiance interpolates them as ppm-cl does).
  Spheres -> ``sphere``.
* **Point lights**: Radiance has no true point light. A point light of intensity I (W/sr) becomes
  a ``light`` sphere of radius ``point_radius`` (default 1 mm) and radiance ``I / (pi r^2)``. A
  uniform Lambertian sphere gives exactly ``I cos(eps) / d^2`` at any point that sees all of it,
  so the irradiance is unchanged. What changes: shadows get a penumbra ``r / d`` wide; the sphere
  blocks the rays that hit it (ppm-cl's point is transparent); and a surface nearer than r cannot
  exist.
* **Spot lights**: the same sphere, with a ``brightfunc`` (``ppmcl.cal``: ``cos^n(theta)`` inside
  the hard cone, 0 outside), the same intensity law as ppm-cl's.
* **Area lights** -> ``light`` polygons of the same radiance, one-sided towards the winding normal
  as in ppm-cl. A Radiance ``light`` does not reflect, whereas ppm-cl's lamp keeps its albedo. The
  difference is the light that falls back on the lamp.
* **Luminaires** -> ``ies2rad`` on the *same file* (its own parser, checked against ours in
  ``tests/test_luminaires.py``), with ``-i point_radius``: its photometric dimensions are replaced
  by a sphere of that radius, the same point source ppm-cl emits from. Radiance names that sphere
  an ``illum``, which is invisible to ordinary rays, like ppm-cl's point. ``-m`` carries the
  scene's multiplier, maintenance factor and target flux (the ratio of the scene's table flux to
  the file's). The result is placed with ``xform``: the rotation of ppm-cl's luminaire frame
  (ies2rad's local frame is ppm-cl's: nadir -Z, C = 0 along +X, C = 90 along +Y). EULUMDAT files
  (which ies2rad does not read) are written as an IES LM-63 file of the table ppm-cl read; that is
  noted, because the check is then not independent. A colour other than white is applied to the
  ``illum``'s RGB directly, as radiance = candela / 179 x the normalised colour, ppm-cl's own
  conversion.
* **Sensors** -> points for ``rtrace -I``, from each point along the sensor's measuring normal.
  A sensor plane is virtual in both programs and blocks nothing.
* **Not exported**: ppm-cl's render options (photon counts, radii). Radiance's settings are the
  caller's (``rtrace`` options).
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import PpmClError
from ..photometry import read_photometry
from .types import AreaLight, LuminaireLight, PointLight, Scene, SpotLight

#: Radius (scene units, metres) of the sphere that stands in for a point light or a luminaire.
POINT_RADIUS = 1e-3

_CAL = """\
{ ppm-cl's spot light: I(theta) = I0 cos^n(theta) inside a hard cone, 0 outside (theta from the
  axis A3..A5, unit, world frame); Dx, Dy, Dz point from the lit point to the light, so the
  emitted direction is -D.  A1 = n, A2 = cos(cone) }
ppm_spot_c = -(Dx*A3 + Dy*A4 + Dz*A5);
ppm_spot = if(ppm_spot_c - A2, if(A1, ppm_spot_c^A1, 1), 0);
"""


class RadianceError(PpmClError, RuntimeError):
    """Radiance's binaries are missing or one of them failed (the message says which and why)."""


def _pyradiance_root() -> Path | None:
    """The folder of the ``pyradiance`` wheel (its ``bin`` and ``lib``), or None."""
    try:
        import pyradiance
    except ImportError:
        return None
    return Path(pyradiance.__file__).parent


def radiance_bin(name: str) -> str:
    """The path of Radiance's program ``name``: pyradiance's bundled binary if installed, else
    ``PATH``; :class:`RadianceError` if neither has it."""
    root = _pyradiance_root()
    if root is not None and (root / "bin" / name).is_file():
        return str(root / "bin" / name)
    found = shutil.which(name)
    if found:
        return found
    raise RadianceError(f"Radiance's {name!r} is not installed: pip install pyradiance (in ppm-cl's 'test' "
                        "and 'reference' extras), or put Radiance's bin folder on PATH")


def radiance_env() -> dict:
    """The environment for Radiance's programs: ``RAYPATH`` includes its library (``source.cal``) and
    ``PATH`` its programs (for any ``!`` command that ``oconv`` runs)."""
    env = dict(os.environ)
    root = _pyradiance_root()
    if root is not None:
        env["RAYPATH"] = os.pathsep.join([".", str(root / "lib")] + ([env["RAYPATH"]] if env.get("RAYPATH") else []))
        env["PATH"] = os.pathsep.join([str(root / "bin"), env.get("PATH", "")])
    return env


def run_radiance(args: list, *, cwd, stdin: bytes | None = None, timeout: float | None = None) -> bytes:
    """Run a Radiance program; its stdout, or :class:`RadianceError` with its stderr."""
    cmd = [radiance_bin(str(args[0]))] + [str(a) for a in args[1:]]
    try:
        r = subprocess.run(cmd, cwd=cwd, input=stdin, capture_output=True, timeout=timeout, env=radiance_env())
    except subprocess.TimeoutExpired as e:
        raise RadianceError(f"{args[0]} ran past {timeout} s: {' '.join(cmd[1:])}") from e
    if r.returncode != 0:
        raise RadianceError(f"{args[0]} failed (exit {r.returncode}) in {cwd}: {' '.join(map(str, args[1:]))}\n"
                            f"{r.stderr.decode(errors='replace').strip()}")
    return r.stdout


@dataclass
class RadianceExport:
    """What :func:`to_radiance` wrote (paths absolute)."""

    folder: Path
    rad: Path                                   # scene.rad: every primitive, or includes of them
    octree: Path | None                         # scene.oct (None: oconv not run)
    sensors: dict = field(default_factory=dict)  # sensor name -> its .pts file
    view: Path | None = None
    notes: list = field(default_factory=list)    # what does not map exactly, one sentence each
    albedo: dict = field(default_factory=dict)   # diffuse modifier name (m<k>) -> its RGB albedo

    def sensor_input(self, name: str) -> bytes:
        return Path(self.sensors[name]).read_bytes()


def _f(x) -> str:
    return f"{float(x):.9g}"


def _vec(v) -> str:
    return " ".join(_f(x) for x in np.asarray(v, float).reshape(-1))


def _prim(modifier: str, kind: str, ident: str, strings=(), reals=()) -> str:
    s = " ".join(str(x) for x in strings)
    r = " ".join(_f(x) for x in reals)
    return f"{modifier} {kind} {ident}\n{len(strings)}{(' ' + s) if s else ''}\n0\n{len(reals)}{(' ' + r) if r else ''}\n"


def _material(k: int, mat, notes: list) -> str:
    c = np.clip(np.asarray(mat.color, float).reshape(3), 0.0, 1.0)
    name = f"m{k}"
    if mat.kind == "diffuse":
        return f"# {mat.name}: diffuse\n" + _prim("void", "plastic", name, reals=(*c, 0, 0))
    if mat.kind == "mirror":
        return f"# {mat.name}: mirror\n" + _prim("void", "metal", name, reals=(*c, 1, 0))
    if mat.kind == "glass":
        if not np.allclose(c, 1.0):
            notes.append(f"material {mat.name!r}: glass tint {c.tolist()} is per interface in ppm-cl and has no "
                         "Radiance equivalent (dielectric colour is per unit length); written clear (1 1 1)")
        return f"# {mat.name}: glass, ior {mat.ior}\n" + _prim("void", "dielectric", name, reals=(1, 1, 1, mat.ior, 0))
    raise PpmClError(f"material {mat.name!r}: kind {mat.kind!r} has no Radiance equivalent")


def _euler_xyz(frame: np.ndarray) -> tuple[float, float, float]:
    """Angles (degrees) a, b, c with frame = Rz(c) Ry(b) Rx(a): ``xform -rx a -ry b -rz c``
    applies Rx first, then Ry, then Rz."""
    m = np.asarray(frame, float)
    b = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    if abs(m[2, 0]) < 1.0 - 1e-12:
        a = math.atan2(m[2, 1], m[2, 2])
        c = math.atan2(m[1, 0], m[0, 0])
    else:                                      # gimbal lock: put everything into a
        a = math.atan2(-m[1, 2], m[1, 1])
        c = 0.0
    return math.degrees(a), math.degrees(b), math.degrees(c)


def _write_ies(photometry, path: Path) -> None:
    """An IES LM-63-2002 file holding ``photometry``'s table (type C, all C planes, absolute cd)."""
    c, g = np.asarray(photometry.c_angles, float), np.asarray(photometry.gamma_angles, float)
    cd = np.asarray(photometry.candela, float)
    lines = ["IESNA:LM-63-2002", "[TEST] written by ppm-cl from its own parse of a luminaire file", "TILT=NONE",
             f"1 -1 1 {len(g)} {len(c)} 1 2 0 0 0", "1.0 1.0 0"]
    lines += [" ".join(_f(x) for x in g), " ".join(_f(x) for x in c)]
    lines += [" ".join(_f(x) for x in row) for row in cd]
    path.write_text("\n".join(lines) + "\n")


def _luminaire(i: int, light: LuminaireLight, folder: Path, radius: float, notes: list) -> str:
    src = Path(light.file)
    name = f"lum{i}"
    if src.suffix.lower() == ".ies":
        shutil.copy(src, folder / f"{name}.ies")
        file_flux = read_photometry(src).flux()
    else:
        _write_ies(light.photometry, folder / f"{name}.ies")
        file_flux = light.photometry.flux()
        notes.append(f"light {i}: {src.name} is not IES (ies2rad reads IES only); exported as an IES file of "
                     "ppm-cl's own parse of it, so Radiance does not check the parser here")
    mult = light.photometry.flux() / file_flux if file_flux > 0 else 0.0
    run_radiance(["ies2rad", "-dm", "-t", "default", "-i", _f(radius), "-m", _f(mult), "-o", name, f"{name}.ies"],
                 cwd=folder, timeout=60)
    col = np.asarray(light.colour, float).reshape(3)
    if not np.allclose(col, 1.0):                 # ies2rad's "default" lamp is white: put the colour in
        rad = (folder / f"{name}.rad").read_text()
        white = f"'{name}_dist' illum '{name}_light'\n0\n0\n3 1 1 1"
        if white not in rad:
            raise RadianceError(f"ies2rad's output {folder / (name + '.rad')} is not in the form expected")
        (folder / f"{name}.rad").write_text(rad.replace(white, white[:-5] + _vec(col)))
    a, b, c = _euler_xyz(light.frame)
    p = np.asarray(light.position, float)
    placed = run_radiance(["xform", "-rx", _f(a), "-ry", _f(b), "-rz", _f(c), "-t", *(_f(x) for x in p),
                           f"{name}.rad"], cwd=folder, timeout=60)
    return (f"# light {i}: luminaire {src.name} ({light.photometry.flux():.6g} lm), ies2rad -i {radius}, placed "
            f"by xform -rx {_f(a)} -ry {_f(b)} -rz {_f(c)} -t {_vec(p)}\n" + placed.decode())


def _point_sphere(i: int, position, intensity, radius: float, pattern: str | None = None) -> str:
    L = np.asarray(intensity, float).reshape(3) / (math.pi * radius * radius)
    mod = pattern or "void"
    return _prim(mod, "light", f"l{i}", reals=tuple(L)) + _prim(f"l{i}", "sphere", f"l{i}.s",
                                                                 reals=(*np.asarray(position, float), radius))


def _mesh(k: int, tris: np.ndarray, normals: np.ndarray, folder: Path) -> str:
    """Triangles with corner normals -> ``mk.obj`` -> ``obj2mesh`` -> ``mk.rtm``; returns the
    ``mesh`` primitive."""
    t = np.asarray(tris, float).reshape(-1, 3, 3)
    n = np.asarray(normals, float).reshape(-1, 3, 3)
    lines = ["v " + _vec(v) for v in t.reshape(-1, 3)]
    lines += ["vn " + _vec(v) for v in n.reshape(-1, 3)]   # no usemtl: the faces take the mesh's modifier
    lines += [f"f {3 * j + 1}//{3 * j + 1} {3 * j + 2}//{3 * j + 2} {3 * j + 3}//{3 * j + 3}" for j in range(len(t))]
    (folder / f"mesh{k}.obj").write_text("\n".join(lines) + "\n")
    run_radiance(["obj2mesh", f"mesh{k}.obj", f"mesh{k}.rtm"], cwd=folder, timeout=300)
    return _prim(f"m{k}", "mesh", f"mesh{k}", strings=(f"mesh{k}.rtm",))


def _polygons(tv: np.ndarray, tm: np.ndarray, use: np.ndarray):
    """(first triangle index, (n, 3) vertices) of the polygons for the triangles ``use`` selects:
    a pair ``(a, b, c), (a, c, d)`` of one material that is a parallelogram (a quad as
    :func:`ppm_cl.scene.geometry.quad` makes it) becomes the one polygon ``a b c d``; every other
    triangle stays a triangle. Radiance samples a polygon light source over cells of its bounding
    rectangle, and a right triangle's cells are not its own: a 1 x 0.5 lamp exported as two
    triangles put 9 % errors (opposite signs across the diagonal) into the irradiance under it;
    as one quad, 0.6 % at rtrace's default -ds and 0.2 % at -ds 0.01 (tests/test_radiance.py)."""
    j, n = 0, len(tv)
    while j < n:
        if not use[j]:
            j += 1
            continue
        a, b, c = tv[j]
        if j + 1 < n and use[j + 1] and tm[j + 1] == tm[j]:
            a2, c2, d = tv[j + 1]
            nrm = np.cross(b - a, c - a)
            tol = 8.0 * float(np.finfo(np.float32).eps) * max(np.abs(tv[j]).max(), np.abs(d).max(), 1e-30)
            # a parallelogram (d - a = c - b, to float32 rounding) is planar by construction; two
            # facets of a curved mesh are not, and Radiance warns about (and mis-shades) them
            if (np.array_equal(a, a2) and np.array_equal(c, c2) and np.abs((d - a) - (c - b)).max() <= tol
                    and np.dot(np.cross(c - a, d - a), nrm) > 0):
                yield j, np.array([a, b, c, d])
                j += 2
                continue
        yield j, tv[j]
        j += 1


def _view(scene: Scene) -> str:
    cam = scene.camera
    f, _, _ = cam.frame()
    vh = 2.0 * math.degrees(math.atan(math.tan(math.radians(cam.fov_y) / 2) * cam.width / cam.height))
    return (f"rview -vtv -vp {_vec(cam.position)} -vd {_vec(f)} -vu {_vec(cam.up)} -vv {_f(cam.fov_y)} "
            f"-vh {_f(vh)}\n")


def to_radiance(scene: Scene, folder, *, point_radius: float = POINT_RADIUS, octree: bool = True) -> RadianceExport:
    """Write ``scene`` as a Radiance scene into ``folder`` (created; files there are replaced).
    See the module text for the mapping."""
    folder = Path(folder).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    if not point_radius > 0:
        raise PpmClError(f"point_radius = {point_radius!r}: must be > 0")
    notes: list[str] = []
    albedo: dict = {}
    out = [f"# {scene.name or scene.path}: exported by ppm-cl (ppm_cl/scene/radiance.py)\n"]
    light_of = {f"__light_{i}": l for i, l in enumerate(scene.lights) if isinstance(l, AreaLight)}
    for k, mat in enumerate(scene.materials):
        if mat.name in light_of:
            out.append(f"# {mat.name}: area light\n" + _prim("void", "light", f"m{k}",
                                                             reals=tuple(np.asarray(light_of[mat.name].radiance, float))))
            if np.any(np.asarray(mat.color, float) > 0):
                notes.append(f"{mat.name}: a Radiance light does not reflect; ppm-cl's lamp has albedo "
                             f"{np.asarray(mat.color, float).tolist()}")
        else:
            out.append(_material(k, mat, notes))
            if mat.kind == "diffuse":
                albedo[f"m{k}"] = np.asarray(mat.color, float).reshape(3)
    tv = np.asarray(scene.tri_verts, float).reshape(-1, 3, 3)
    tm = np.asarray(scene.tri_mat, int)
    tn = scene.tri_normals
    smooth = np.zeros(len(tv), bool) if tn is None else np.any(np.asarray(tn) != 0, axis=(1, 2))
    for k in range(len(scene.materials)):
        sel = (tm == k) & smooth
        if sel.any():
            out.append(_mesh(k, tv[sel], np.asarray(tn)[sel], folder))
    for j, poly in _polygons(tv, tm, ~smooth):
        out.append(_prim(f"m{tm[j]}", "polygon", f"t{j}", reals=tuple(poly.reshape(-1))))
    for j, (s, k) in enumerate(zip(np.asarray(scene.spheres, float).reshape(-1, 4),
                                   np.asarray(scene.sphere_mat, int))):
        out.append(_prim(f"m{k}", "sphere", f"s{j}", reals=(*s[:3], s[3])))
    need_cal = False
    for i, light in enumerate(scene.lights):
        if isinstance(light, PointLight):
            out.append(f"# light {i}: point, {np.asarray(light.intensity, float).tolist()} W/sr, as a sphere of "
                       f"radius {point_radius}\n" + _point_sphere(i, light.position, light.intensity, point_radius))
        elif isinstance(light, SpotLight):
            need_cal = True
            a = np.asarray(light.direction, float)
            a = a / np.linalg.norm(a)
            pat = _prim("void", "brightfunc", f"spot{i}", strings=("ppm_spot", "ppmcl.cal"),
                        reals=(light.falloff, light.cos_cone(), *a))
            out.append(f"# light {i}: spot, cone {light.cone_angle} deg, falloff {light.falloff}\n" + pat
                       + _point_sphere(i, light.position, light.intensity, point_radius, f"spot{i}"))
        elif isinstance(light, AreaLight):
            pass                                   # its triangles are polygons of a `light` material above
        elif isinstance(light, LuminaireLight):
            out.append(_luminaire(i, light, folder, point_radius, notes))
        else:
            raise PpmClError(f"light {i}: {type(light).__name__} has no Radiance export")
    if need_cal:
        (folder / "ppmcl.cal").write_text(_CAL)
    rad = folder / "scene.rad"
    rad.write_text("\n".join(out))
    sensors = {}
    for s in scene.sensors:
        p = s.world()
        n = np.broadcast_to(np.asarray(s.normal, float), p.shape)
        path = folder / f"{s.name}.pts"
        np.savetxt(path, np.hstack([p, n]), fmt="%.9g")
        sensors[s.name] = path
    view = folder / "view.vf"
    view.write_text(_view(scene))
    oct_path = None
    if octree:
        oct_path = folder / "scene.oct"
        oct_path.write_bytes(run_radiance(["oconv", "-f", rad.name], cwd=folder, timeout=600))
    return RadianceExport(folder=folder, rad=rad, octree=oct_path, sensors=sensors, view=view, notes=notes,
                          albedo=albedo)


#: Radiance's own luminance weights for its RGB (``bright()`` in color.h), for its own lux.
RADIANCE_WEIGHTS = (0.265, 0.670, 0.065)

__all__ = ["to_radiance", "RadianceExport", "RadianceError", "radiance_bin", "run_radiance", "POINT_RADIUS",
           "RADIANCE_WEIGHTS"]
