"""Ray-tracing throughput of ``ppm_cl.intersect`` (OpenCL BVH) against Embree (embreex).

For meshes of ~1k, ~100k and ~1M triangles (displaced icospheres) and two ray sets, coherent
(a pinhole camera's grid of rays from one point) and incoherent (random origins around the
mesh, random directions), it prints closest-hit rays/s of both and their ratio, plus BVH build
times. Our time is the kernel plus the ray upload and the t/prim/normal read-back, warm (after a
warm-up launch); Embree's is ``EmbreeScene.run(..., output=1)`` (t, prim, normal, uv), which
embreex runs on one thread. Every timing is the best of ``--repeat`` runs; next to wall-clock
rays/s it prints rays per CPU-second of the process (per-core efficiency), which is what to
compare when other work shares the cores.

    python scripts/bench_trace.py            # 1k, 100k, 1M triangles, 1M rays
    python scripts/bench_trace.py --quick    # skips the 1M mesh
"""
from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import pyopencl as cl
import trimesh

from ppm_cl.device import open_device
from ppm_cl.intersect import geometry_scene
from ppm_cl.scene.buffers import DeviceScene


def displaced_icosphere(subdivisions: int, seed: int = 0, amount: float = 0.08) -> trimesh.Trimesh:
    """An icosphere with a smooth random radial displacement (not convex, no symmetry)."""
    m = trimesh.creation.icosphere(subdivisions)
    rng = np.random.default_rng(seed)
    v = m.vertices
    k = rng.normal(size=(6, 3)) * 3.0
    ph = rng.uniform(0, 2 * np.pi, 6)
    bump = np.sin(v @ k.T + ph).sum(axis=1) / 6.0
    return trimesh.Trimesh(v * (1.0 + amount * bump)[:, None], m.faces, process=False)


def coherent_rays(n: int, eye=(0.0, 0.3, 3.0), fov_deg: float = 45.0):
    side = int(np.sqrt(n))
    eye = np.asarray(eye, np.float64)
    f = -eye / np.linalg.norm(eye)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    s = np.tan(np.radians(fov_deg) / 2)
    x, y = np.meshgrid((np.arange(side) + 0.5) / side * 2 - 1, (np.arange(side) + 0.5) / side * 2 - 1)
    d = f + s * (x.reshape(-1, 1) * r - y.reshape(-1, 1) * u)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(eye, d.shape).astype(np.float32), d.astype(np.float32)


def incoherent_rays(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    o = rng.uniform(-1.5, 1.5, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o.astype(np.float32), d.astype(np.float32)


class OurTracer:
    def __init__(self, dev, tri_verts):
        self.dev = dev
        t0 = time.perf_counter()
        self.ds = DeviceScene(dev, geometry_scene(tri_verts))
        self.setup_time = time.perf_counter() - t0
        self.kernel = dev.kernel("trace.cl", "intersect_rays")

    def run(self, org4, dir4):
        """Upload the rays, trace, read t/prim/normal back (buffers allocated once per size)."""
        dev, n = self.dev, len(org4)
        if getattr(self, "_n", None) != n:
            self._n = n
            self._bufs = [dev.empty(16 * n), dev.empty(16 * n), dev.empty(4 * n), dev.empty(4 * n), dev.empty(16 * n)]
            self._out = (np.empty(n, np.float32), np.empty(n, np.int32), np.empty((n, 4), np.float32))
        bo, bd, bt, bp, bn = self._bufs
        t, p, nrm = self._out
        q = dev.queue
        cl.enqueue_copy(q, bo, org4, is_blocking=False)
        cl.enqueue_copy(q, bd, dir4, is_blocking=False)
        dev.launch(self.kernel, n, *self.ds.scene_args, bo, bd, bt, bp, bn)
        cl.enqueue_copy(q, t, bt, is_blocking=False)
        cl.enqueue_copy(q, p, bp, is_blocking=False)
        cl.enqueue_copy(q, nrm, bn, is_blocking=True)
        return t, p


class EmbreeTracer:
    def __init__(self, mesh):
        from embreex import mesh_construction, rtcore_scene
        t0 = time.perf_counter()
        self.scene = rtcore_scene.EmbreeScene()
        mesh_construction.TriangleMesh(self.scene, mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32))
        self.scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # commits the BVH
        self.setup_time = time.perf_counter() - t0

    def run(self, o, d):
        r = self.scene.run(o, d, output=1)
        return r["tfar"], r["primID"]


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)   # every thread of this process (PoCL's too)
    return r.ru_utime + r.ru_stime


def best_time(fn, repeat):
    """(best wall seconds, best CPU seconds, last result) over ``repeat`` runs."""
    best = best_cpu = np.inf
    out = None
    for _ in range(repeat):
        c0, t0 = _cpu(), time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, _cpu() - c0)
    return best, best_cpu, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the ~1M-triangle mesh")
    ap.add_argument("--rays", type=int, default=1 << 20, help="rays per set (default 1M)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--device", default=None, help="OpenCL device spec (ppm_cl.device.select_devices)")
    args = ap.parse_args(argv)

    dev = open_device(args.device)
    info = dev.info
    print(f"device: {info['device']} ({info['platform_version']}), {info['compute_units']} compute units")
    sizes = [(3, "1k"), (6, "100k")] + ([] if args.quick else [(8, "1M")])
    ray_sets = {"coherent": coherent_rays(args.rays), "incoherent": incoherent_rays(args.rays)}

    rows = []
    for sub, label in sizes:
        mesh = displaced_icosphere(sub)
        tv = mesh.triangles.astype(np.float32)
        ours = OurTracer(dev, tv)
        emb = EmbreeTracer(mesh)
        for kind, (o, d) in ray_sets.items():
            n = len(o)
            org4 = np.zeros((n, 4), np.float32)
            dir4 = np.zeros((n, 4), np.float32)
            org4[:, :3], dir4[:, :3], dir4[:, 3] = o, d, np.inf
            ours.run(org4[:1024], dir4[:1024])                      # warm-up (kernel compile)
            t_ours, c_ours, (t, p) = best_time(lambda: ours.run(org4, dir4), args.repeat)
            t_emb, c_emb, (te, pe) = best_time(lambda: emb.run(o, d), args.repeat)
            hit, hit_e = p >= 0, pe >= 0
            agree = float(np.mean(hit == hit_e))
            rows.append((label, len(tv), kind, n, hit.mean(), n / t_ours, n / t_emb, n / c_ours, n / c_emb,
                         agree, ours.ds.build_time, emb.setup_time))
            print(f"  {label:>5} {kind:<10} ours {n / t_ours / 1e6:7.2f} Mrays/s  "
                  f"embree {n / t_emb / 1e6:7.2f} Mrays/s", flush=True)

    print()
    cols = ["mesh", "tris", "rays", "hit %", "ours Mray/s", "embree Mray/s", "ours/embree",
            "ours Mray/cpu-s", "embree Mray/cpu-s", "agree %", "BVH build s", "embree build s"]
    table = []
    for label, nt, kind, n, hr, ro, re_, co, ce, ag, bt, et in rows:
        table.append([label, str(nt), kind, f"{100 * hr:.1f}", f"{ro / 1e6:.2f}", f"{re_ / 1e6:.2f}",
                      f"{ro / re_:.2f}", f"{co / 1e6:.2f}", f"{ce / 1e6:.2f}", f"{100 * ag:.3f}",
                      f"{bt:.2f}", f"{et:.2f}"])
    w = [max(len(c), *(len(r[i]) for r in table)) for i, c in enumerate(cols)]
    print("| " + " | ".join(c.ljust(k) for c, k in zip(cols, w)) + " |")
    print("|" + "|".join("-" * (k + 2) for k in w) + "|")
    for r in table:
        print("| " + " | ".join(v.rjust(k) for v, k in zip(r, w)) + " |")
    print("\nMray/s: wall clock, best of the repeats (ours: both cores through PoCL; embreex: one thread).\n"
          "Mray/cpu-s: rays per CPU-second of this process, i.e. per-core efficiency, insensitive to other load.")

if __name__ == "__main__":
    main()
