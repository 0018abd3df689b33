"""Struct layouts shared by the host and the kernels: one numpy dtype each, the C from it.

Only a buffer that the kernels read as a *struct* has an entry here: the material table
(``__global const Material*`` in ``cl/eye.cl`` and ``cl/photons.cl``) and the area lights'
triangles (``direct_area`` in ``cl/trace.cl``, built by ``ppm_cl.direct.DirectLight``). The other buffers
are plain float4 (or uint, int) arrays indexed by hand, and their layouts are written where
they are made: ``cl/types.h`` lists them all.

:func:`c_declarations` turns each dtype into a C ``typedef`` with
``pyopencl.tools.match_dtype_to_c_struct`` (which also compiles a small kernel to check that
the device's offsets and size agree with numpy's) and registers it with
``pyopencl.tools.get_or_register_dtype``. :meth:`ppm_cl.device.Device.program` puts the
declarations in front of every program's source. A field is a float32 (or int32, uint32)
scalar or a 2-, 4-, 8- or 16-vector of one: no 3-vectors in buffer structs, because their
alignment differs between the host and the devices.

The module imports pyopencl only inside :func:`c_declarations`, so that the dtypes (and
:mod:`ppm_cl.limits`, which sizes buffers with them) can be used without a device.
"""
from __future__ import annotations

import numpy as np

#: One row of the material table (``Scene.material_table``), ``Material`` in the kernels.
MATERIAL = np.dtype([
    ("color", np.float32, (4,)),     # rgb: diffuse albedo, mirror reflectance or glass tint; w: kind (MAT_*)
    ("emission", np.float32, (4,)),  # rgb: emitted radiance (area lights); w: index of refraction (glass)
])

#: One triangle of an area light, for the shadow rays of ``direct_area`` (cl/trace.cl; a light's
#: triangles are consecutive rows); ``AreaTriangle`` in the kernels.
AREA_TRIANGLE = np.dtype([
    ("v0", np.float32, (4,)),         # xyz: first vertex; w: the light's area CDF at this triangle's end
    ("e1", np.float32, (4,)),         # xyz: v1 - v0
    ("e2", np.float32, (4,)),         # xyz: v2 - v0
    ("normal", np.float32, (4,)),     # xyz: unit emitting normal, (v1 - v0) x (v2 - v0) normalised
])

#: The C name of every struct the kernels read, and its dtype.
STRUCTS: dict[str, np.dtype] = {"Material": MATERIAL, "AreaTriangle": AREA_TRIANGLE}

_VECTOR_SIZES = (2, 4, 8, 16)
_SCALARS = {np.dtype(np.float32): "float", np.dtype(np.int32): "int", np.dtype(np.uint32): "uint"}


def _cl_dtype(name: str, dtype: np.dtype) -> np.dtype:
    """``dtype`` with each (scalar, (n,)) field as pyopencl's n-vector type (C: float4, ...)."""
    import pyopencl.cltypes as cltypes

    fields = []
    for field in dtype.names:
        ft, offset = dtype.fields[field][:2]
        base, shape = (ft.subdtype if ft.subdtype is not None else (ft, ()))
        if base not in _SCALARS or len(shape) > 1 or (shape and shape[0] not in _VECTOR_SIZES):
            raise TypeError(f"struct {name}: field {field!r} is {ft}; use a float32/int32/uint32 scalar or "
                            f"a vector of {_VECTOR_SIZES} of one (no 3-vectors in buffer structs)")
        fields.append((field, getattr(cltypes, f"{_SCALARS[base]}{shape[0]}") if shape else base))
    return np.dtype(fields)


def c_declarations(device, cache=None, identity: dict | None = None) -> str:
    """The C typedefs of :data:`STRUCTS` for ``device`` (a ``pyopencl.Device``), checked on it
    (once per device and process: pyopencl memoizes the check). With ``cache`` (a
    :class:`ppm_cl.device.ProgramCache`) and the device's ``identity``
    (:func:`ppm_cl.device.device_identity`), a declaration already checked on a device of that
    identity, for the same dtype and pyopencl, is taken from the cache instead of compiling and
    running the check kernel again (50-110 ms of start-up here); a damaged entry is checked anew."""
    import hashlib

    import pyopencl.tools as cltools

    out = []
    for name, dtype in STRUCTS.items():
        key = None
        if cache is not None and identity is not None:
            key = hashlib.sha256(repr(("layout", 1, name, dtype.descr, sorted(identity.items()))).encode()).hexdigest()
            hit = cache.load(key)
            if hit is not None:
                cltools.get_or_register_dtype(name, _cl_dtype(name, dtype))
                out.append(hit.decode())
                continue
        matched, decl = cltools.match_dtype_to_c_struct(device, name, _cl_dtype(name, dtype))
        offsets = [matched.fields[f][1] for f in dtype.names]
        if matched.itemsize != dtype.itemsize or offsets != [dtype.fields[f][1] for f in dtype.names]:
            raise RuntimeError(f"struct {name}: {device.name.strip()} lays it out in {matched.itemsize} bytes with "
                               f"offsets {offsets}; ppm_cl.layouts has {dtype.itemsize} bytes, "
                               f"{[dtype.fields[f][1] for f in dtype.names]}")
        cltools.get_or_register_dtype(name, matched)
        out.append(decl)
        if key is not None:
            cache.store(key, decl.encode())
    return "".join(out)
