"""Passes on a Dask cluster: blocks of passes on the workers, merged on the host in pass order.

With the global radius schedule every pass is a function of (seed, pass index) alone: its radii
are ``R_j^2 = R_1^2 prod (k + alpha)/(k + 1)`` and its photons and eye rays come from the
counter-based RNG keyed by the pass index. So a *block* of passes ``[j0, j1]`` can run anywhere on
a fresh :class:`~ppm_cl.progressive.ProgressiveState` (the host's ``r1_sq``/``rl1_sq``,
``passes = j0 - 1``, zero sums), and its sums added to the host's: every field of the state is a
sum over passes except the radii constants (``r1_sq``, ``rl1_sq``, ``r_sq``) and the per-pixel
schedule's ``n_acc``/``tau``, which this path refuses. The sensors (:class:`~ppm_cl.sensors.SensorStats`)
are the same again: their points' state is a :class:`ProgressiveState` of its own (global schedule,
its own initial radii, sent to the workers in the payload), beside two per-sensor sums
(``SensorStats.SUMS``); a block returns both parts and the host merges both in the same order.

Host (:class:`ClusterRenderer`, a :class:`~ppm_cl.render.Renderer` whose :meth:`step` merges
one block): parses the scene, runs the pilot pass for the initial radius, ships the parsed scene
once (:func:`make_payload`: arrays, not paths; the worker checks the ppm-cl version and a digest
of its Python and OpenCL sources against the host's), keeps a window of blocks submitted ahead,
and merges them strictly in pass order, whichever finished first. After each merged block it
estimates (the image and the sensors, as :meth:`Renderer.step` does), logs one record and applies
:func:`ppm_cl.run.loop`'s stop rules (the same loop: this
module copies none of them); the stop cancels the blocks in flight and discards any finished past
it, so the stop is deterministic too. Result for a given seed and ``block_passes``: bit-identical
however many workers ran it and in whatever order they finished (among identical devices).

Worker (:func:`run_block`): opens its OpenCL device once per process (its own PoCL context, with
``POCL_MAX_PTHREAD_COUNT`` set so that the workers of one machine share its cores instead of each
taking them all), keeps the scene's buffers and kernels built between tasks (keyed by a hash of the
scene arrays and the options that shape a pass), and returns the block's sums as float64 arrays.

Faults: a worker that dies mid-block (SIGKILL) loses its block; the scheduler runs it again on
another worker (and the host resubmits it under a new key if the scheduler gives up), and since the
block is a pure function of its pass range the rerun gives the same bits; each block is merged
once, by its index. A worker that cannot open its device or build the kernels raises
:class:`WorkerSetupError`, is named on stderr and in the outputs' metadata, and gets no more blocks.

Why the sums travel whole: the stop rule is evaluated after every block in order, so the host needs
every block's contribution in order; worker-side accumulation could only be made reproducible by
giving up that per-block stop (see docs/distributed.md for the bytes, the measurements and the
scaling model).
"""
from __future__ import annotations

import hashlib
import logging
import os
import pickle
import re
import secrets
import socket
import sys
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import asdict, fields, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from . import __version__
from .errors import PpmClError
from .options import NOT_SPLITTABLE, OPTIONS, OptionError, RenderOptions, from_sources
from .progressive import SCHEDULE_ALIASES, Progressive, ProgressiveState, block_last_pass, schedule_factor
from .render import NonFiniteError, Renderer

#: Fields of :class:`ProgressiveState` that are not sums over passes (the radii constants, the
#: per-pixel schedule's accumulators, the counters merged on their own).
NOT_SUMMED = ("passes", "emitted", "r1_sq", "rl1_sq", "r_sq", "n_acc", "tau", "scale", "edge")
#: Whether a render's state already shows the work of an 'auto' option a cluster cannot split
#: (options.NOT_SPLITTABLE): a radius scaled, an edge pixel marked.
USED = {"adaptive_radius": lambda st: bool(np.any(st.scale != 1.0)), "edge_rays": lambda st: bool(np.any(st.edge))}
#: The per-pass sums a block returns and the host adds, in this order.
SUMMED = tuple(f.name for f in fields(ProgressiveState) if f.name not in NOT_SUMMED)
#: Tries of one block before the render gives up on it (worker deaths the scheduler itself
#: reschedules do not count; errors and scheduler give-ups do).
MAX_ATTEMPTS = 4

log = logging.getLogger("ppm_cl.cluster")


class ClusterError(PpmClError, RuntimeError):
    """The cluster cannot be reached, no worker can run the blocks, or a block keeps failing."""


class WorkerSetupError(PpmClError, RuntimeError):
    """A worker that cannot run blocks: another ppm-cl version or source, no device, a kernel build
    that fails. It is reported by name and gets no more blocks."""

    def __init__(self, worker: str, why: str):
        super().__init__(f"worker {worker}: {why}")
        self.worker, self.why = worker, why

    def __reduce__(self):
        return type(self), (self.worker, self.why)


# --- what runs where ----------------------------------------------------------------------------

def parse_cluster(spec) -> tuple[str, object]:
    """``("local", N)`` for ``local:N``, ``("address", spec)`` for a scheduler address
    (``tcp://HOST:PORT``, ``tls://...``), ``("client", client)`` for a ``distributed.Client``."""
    if isinstance(spec, str):
        m = re.fullmatch(r"local:(\d+)", spec.strip())
        if m and int(m.group(1)) >= 1:
            return "local", int(m.group(1))
        if re.fullmatch(r"(tcp|tls|ucx|ws|wss|inproc)://\S+", spec.strip()):
            return "address", spec.strip()
    elif type(spec).__name__ == "Client" and hasattr(spec, "submit"):
        return "client", spec
    raise OptionError(f"--cluster {spec!r}: expected local:N (N >= 1 worker processes on this machine) or "
                      f"tcp://HOST:PORT (the address of a running Dask scheduler)")


def refuse_unsplittable(o: RenderOptions) -> None:
    """The per-pixel radius schedule cannot be split into blocks: its radii at pass j depend on the
    photon counts of every pass before j, so pass j cannot start before pass j - 1 is merged.
    (The sensors always use the global schedule: they split like the image.) The adaptive radius
    cannot either: each block's scale comes from the merged blocks before it; nor guided emission
    (ppm_cl.guided), whose light selection is learnt from the block before. What is left 'auto' is
    not refused: a cluster render turns it off (:meth:`RenderOptions.splittable`)."""
    o = o.splittable()
    if o.guided_emission:
        raise OptionError("--cluster with guided_emission = true: each block's light selection is learnt from the "
                          "last pass of the block before it, so blocks cannot run ahead on the workers; render "
                          "without --cluster or without guided_emission")
    if o.adaptive_radius:
        raise OptionError("--cluster with adaptive_radius = true: each block's radius scale comes from the merged "
                          "statistics of every block before it, so blocks cannot run ahead on the workers; render "
                          "without --cluster or without adaptive_radius")
    if o.edge_rays_on:
        raise OptionError(f"--cluster with edge_rays = {o.edge_rays}: each block's edge-ray pixels come from the merged "
                          "statistics of every block before it, so blocks cannot run ahead on the workers; render "
                          "without --cluster or with edge_rays = 0")
    if SCHEDULE_ALIASES.get(o.radius_schedule, o.radius_schedule) == "per-pixel":
        raise OptionError("--cluster with radius_schedule = per-pixel: that schedule shrinks each pixel's radius "
                          "by the photons it gathered in every earlier pass, so pass j needs pass j - 1's result "
                          "and the passes cannot be split into blocks; use the global schedule (the default; "
                          "--mode ppm with it distributes too) or render without --cluster")


def cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def tree_root() -> Path:
    """The folder ppm_cl is imported from (the source tree or site-packages)."""
    return Path(__file__).resolve().parent.parent


def local_worker_env(n_workers: int) -> dict:
    """The environment of ``local:N``'s worker processes: this machine's cores split between them
    (PoCL would otherwise start a thread per core in every worker), and this ppm_cl first on the
    import path."""
    threads = str(max(1, cpu_count() // n_workers))
    path = os.pathsep.join(p for p in (str(tree_root()), os.environ.get("PYTHONPATH", "")) if p)
    return {"POCL_MAX_PTHREAD_COUNT": threads, "POCL_CPU_MAX_CU_NUM": threads, "PYTHONPATH": path}


class Connection:
    """A ``distributed.Client`` for a ``--cluster`` spec; ``local:N`` starts (and :meth:`close`
    stops) a LocalCluster of N single-threaded worker processes."""

    def __init__(self, spec):
        kind, value = parse_cluster(spec)
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ClusterError("--cluster needs Dask's distributed: pip install 'ppm-cl[cluster]' "
                               "(or pip install distributed)") from None
        self.cluster, self.owned = None, kind != "client"
        if kind == "client":
            self.client = value
        elif kind == "local":
            self.cluster = LocalCluster(n_workers=value, threads_per_worker=1, processes=True,
                                        dashboard_address="127.0.0.1:0", env=local_worker_env(value),
                                        silence_logs=logging.ERROR, preload=["ppm_cl.cluster"])
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(value, timeout="20s")
            except OSError as err:
                raise ClusterError(f"--cluster {value}: no Dask scheduler answers there ({err})") from None

    def close(self):
        if self.owned:
            self.client.close()
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each ``local:N`` worker process as it starts: Ctrl-C in the
    terminal reaches the whole process group, and it is the host's to handle (it finishes the
    block in flight, writes its outputs and stops the workers), so the workers ignore SIGINT."""
    import signal
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


# --- the payload: what a worker needs, sent once ------------------------------------------------

@lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of ppm_cl's Python sources and the OpenCL sources: two
    processes with the same digest run the same passes."""
    from .device import cl_dir
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    files = sorted(p for p in here.rglob("*.py") if "__pycache__" not in p.parts)
    files += sorted(p for p in cl_dir().iterdir() if p.suffix in (".cl", ".h"))
    for p in files:
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def worker_options(o: RenderOptions) -> RenderOptions:
    """The options a worker's passes depend on: those that may change on resume (termination,
    outputs, the block size) are left at their defaults, so they do not rebuild the worker's kernels."""
    return RenderOptions(**{k: v for k, v in asdict(o).items() if not OPTIONS[k].metadata["resume"]})


def make_payload(r: Renderer, threads: dict | None = None) -> dict:
    """What every worker gets once: the parsed scene (its arrays; the path and file list are
    replaced by a note, so a worker never opens a file), the options, the initial radii (the
    image's, and the sensors' with their pilot, as ``SensorStats.initial_arrays``: a worker runs no
    pilot of its own), the host's version and source digest, and a key (a hash of all of it) for
    the worker's cache."""
    refuse_unsplittable(r.options)
    host = socket.gethostname()
    scene = replace(r.scene, path=f"{host}:{r.scene.path} (parsed on the host)", files=[])
    o = worker_options(r.options)
    st = r.state
    sensors = r.sensors.initial_arrays() if r.sensors is not None else None
    body = (scene, asdict(o), st.r1_sq.tobytes(), st.rl1_sq.tobytes(),
            sorted((k, np.asarray(v).tobytes()) for k, v in (sensors or {}).items()), __version__, source_digest())
    key = hashlib.sha256(pickle.dumps(body, protocol=5)).hexdigest()[:20]
    return {"key": key, "version": __version__, "digest": source_digest(), "host": host, "scene": scene,
            "options": o, "r1_sq": st.r1_sq.copy(), "rl1_sq": st.rl1_sq.copy(), "sensors": sensors,
            "threads": dict(threads or {})}


# --- the worker side ----------------------------------------------------------------------------

_LOCK = threading.Lock()              # one block at a time per process: they share the device
_DEVICES: list | str | None = None    # this process's devices, opened once (or why they could not be)
_RUNNERS: "OrderedDict[str, Renderer | str]" = OrderedDict()     # payload key -> renderer (or why not)
KEEP_RUNNERS = 2


def worker_id() -> str:
    """This Dask worker's address (the name the host reports), or ``local`` outside a worker."""
    try:
        from distributed import get_worker
        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def _devices(threads: dict):
    global _DEVICES
    if _DEVICES is None:
        if "POCL_MAX_PTHREAD_COUNT" not in os.environ:     # before PoCL starts: this machine's share
            n = threads.get(socket.gethostname())
            if n:
                os.environ["POCL_MAX_PTHREAD_COUNT"] = str(n)
                os.environ.setdefault("POCL_CPU_MAX_CU_NUM", str(n))
        try:
            from .device import open_devices
            _DEVICES = open_devices(None)          # PPM_CL_DEVICE on the worker, else PoCL's CPU device
        except Exception as err:  # noqa: BLE001 - any failure is reported by name, not retried here
            _DEVICES = f"no device: {type(err).__name__}: {err}"
    if isinstance(_DEVICES, str):
        raise WorkerSetupError(worker_id(), _DEVICES)
    return _DEVICES


def _runner(p: dict) -> Renderer:
    """This process's renderer for payload ``p`` (devices opened, scene and kernels built once)."""
    got = _RUNNERS.get(p["key"])
    if got is None:
        try:
            if (p["version"], p["digest"]) != (__version__, source_digest()):
                raise RuntimeError(f"runs ppm-cl {__version__} (sources {source_digest()}, from {tree_root()}) but "
                                   f"the host {p['version']} (sources {p['digest']}): install the host's ppm-cl")
            devices = _devices(p["threads"])
            got = Renderer(p["scene"], p["options"], devices, state=ProgressiveState.new(p["r1_sq"], p["rl1_sq"]),
                           sensor_state=p.get("sensors"))
        except WorkerSetupError as err:
            got = err.why
        except Exception as err:  # noqa: BLE001
            got = f"cannot build the scene or kernels: {type(err).__name__}: {err}"
        _RUNNERS[p["key"]] = got
        while len(_RUNNERS) > KEEP_RUNNERS:
            _RUNNERS.popitem(last=False)
    _RUNNERS.move_to_end(p["key"])
    if isinstance(got, str):
        raise WorkerSetupError(worker_id(), got)
    return got


def run_block(p: dict, j0: int, j1: int) -> dict:
    """The Dask task: passes ``j0..j1`` of the render ``p`` describes; returns the block's sums."""
    with _LOCK:
        return block_sums(_runner(p), p["r1_sq"], p["rl1_sq"], j0, j1)


def _part(st: ProgressiveState, j0: int, j1: int) -> dict:
    """One state's share of a block: its :data:`SUMMED` arrays, ``r_sq`` after the block, the passes
    and photons it added."""
    return {"j0": j0, "j1": j1, "passes": st.passes - (j0 - 1), "emitted": st.emitted, "r_sq": st.r_sq,
            "sums": {n: getattr(st, n) for n in SUMMED}}


def block_sums(r: Renderer, r1_sq: np.ndarray, rl1_sq: np.ndarray, j0: int, j1: int) -> dict:
    """Passes ``j0..j1`` on ``r``'s devices, on a fresh state (``passes = j0 - 1``, zero sums), and
    with sensors on fresh sensor sums too (``SensorStats.bind`` to their ``initial_arrays``); ``r``'s
    own state and sensors are left as they were. Returns the image's part (``sums``, the
    :data:`SUMMED` arrays; ``r_sq`` after the block; ``passes``; ``emitted``), ``sensors`` (None
    without: the same for the points, plus ``extra``, the ``SensorStats.SUMS``, and the last pass's
    ``crossed``/``stored`` crossings that its record shows), and what it cost (seconds, stage times,
    stored photons, the worker and its device). A non-finite pass raises :class:`NonFiniteError`."""
    st = ProgressiveState.new(r1_sq, rl1_sq)
    st.passes = j0 - 1
    prog = r.progressive
    saved, pending = prog.committed, prog.pending_arrays()      # the renderer's own sums, left as they were
    prog.state = st
    saved_sensors = r.sensors
    if saved_sensors is not None:
        r.sensors = saved_sensors.bind(r, saved_sensors.initial_arrays())
        r.sensors.state.passes = j0 - 1
    stages0, stored0 = r.group.stage_times(), r.group.stored
    t0 = time.perf_counter()
    try:
        for _ in range(j0, j1 + 1):
            r.run_pass()
        r.progressive.flush()          # the device's partial sums of a block that ends between flushes
    finally:
        prog.state = saved
        if pending:
            prog.restore_pending(pending)
        s, r.sensors = r.sensors, saved_sensors
    sensors = None
    if saved_sensors is not None:
        sensors = {**_part(s.state, j0, j1), "extra": {n: getattr(s, n) for n in s.SUMS},
                   "crossed": s.last_crossed, "stored": s.last_stored}
    return {**_part(st, j0, j1), "sensors": sensors, "seconds": time.perf_counter() - t0,
            "stage_seconds": {k: v - stages0.get(k, 0.0) for k, v in r.group.stage_times().items()},
            "stored": r.group.stored - stored0, "worker": worker_id(), "pid": os.getpid(),
            "device": r.device.info["device"], "finished": time.time()}


def merge(st: ProgressiveState, block: dict, into=None) -> None:
    """Add ``block``'s sums into ``st``; blocks must come in pass order (``j0 = passes + 1``).
    ``block["extra"]`` (the sensors' ``SensorStats.SUMS``) goes into the same-named arrays of ``into``."""
    if block["j0"] != st.passes + 1:
        raise AssertionError(f"block {block['j0']}-{block['j1']} merged after pass {st.passes}")
    for name in SUMMED:
        a = getattr(st, name)
        np.add(a, block["sums"][name], out=a)
    for name, v in block.get("extra", {}).items():
        a = getattr(into, name)
        np.add(a, v, out=a)
    st.r_sq = np.array(block["r_sq"], np.float64)
    st.passes += int(block["passes"])
    st.emitted += int(block["emitted"])


def merge_block(r: Renderer, block: dict) -> None:
    """Merge ``block`` into ``r``: the image's sums into ``r.state``, the sensors' into ``r.sensors``
    (its state, its ``SUMS``, and the crossings of the block's last pass for the record)."""
    merge(r.state, block)
    if r.sensors is not None:
        s = block.get("sensors")
        if s is None:
            raise AssertionError(f"block {block['j0']}-{block['j1']} has no sensor sums (the host has sensors)")
        merge(r.sensors.state, s, into=r.sensors)
        r.sensors.last_crossed, r.sensors.last_stored = int(s["crossed"]), int(s["stored"])


def block_bytes(block: dict) -> int:
    """The bytes of a block's arrays (what it costs on the wire, less a few hundred of framing)."""
    parts = [block] + ([block["sensors"]] if block.get("sensors") else [])
    return int(sum(sum(np.asarray(a).nbytes for a in (*p["sums"].values(), *p.get("extra", {}).values(), p["r_sq"]))
                   for p in parts))


def block_ranges(first: int, cap: float, block_passes: int):
    """The blocks from pass ``first`` on: ``[(k - 1) b + 1, k b]`` cut at ``first`` and at the pass cap."""
    j = first
    while j <= cap:
        j1 = int(min(block_last_pass(j, block_passes), cap))
        yield j, j1
        j = j1 + 1


def serial_blocks(r: Renderer, passes: int, block_passes: int) -> ProgressiveState:
    """The reference a cluster render must equal bit for bit: ``r``'s state (and its sensors') advanced
    to ``passes`` by the same blocks, run one after another in this process and merged in order."""
    st = r.state
    for j0, j1 in block_ranges(st.passes + 1, passes, block_passes):
        merge_block(r, block_sums(r, st.r1_sq, st.rl1_sq, j0, j1))
    return st


# --- the host side ------------------------------------------------------------------------------

class ClusterRenderer(Renderer):
    """A :class:`Renderer` whose :meth:`step` is one block of passes, run on a Dask cluster and
    merged in pass order. Build one from a host renderer (scene parsed, pilot pass run, or a
    checkpoint loaded) with :meth:`attach`; :func:`ppm_cl.run.run` then drives it like any other."""

    window: int | None = None             # blocks in flight; None: twice the workers (at least 2)
    block_steps = True                    # a step is a block: checkpoints at most every checkpoint_seconds

    @classmethod
    def attach(cls, r: Renderer, client, blocks_done: list | None = None, state: ProgressiveState | None = None,
               sensor_state: dict | None = None, **options) -> "ClusterRenderer":
        """``r``'s scene, devices (for the pilot pass) and state (or ``state``), and its sensors' state
        (or ``sensor_state``, as ``SensorStats.arrays``), on ``client``'s workers; ``options``: changes
        to those that may change on resume (the caps, the target, ``block_passes``). ``r`` itself is
        left as it was, unless its state is taken over."""
        from .options import resume_conflicts
        bad = resume_conflicts(asdict(r.options), options)
        if bad:
            raise OptionError("attach: these options shape the passes: " + "; ".join(bad))
        # what 'auto' turned on and a cluster cannot split, while no block has used it yet (no radius
        # scaled, no edge pixel marked): so far the render is the one without it, so it goes on without
        auto = getattr(r, "auto_options", ())
        off = {k: v for k, v in NOT_SPLITTABLE.items()
               if k in auto and getattr(r.options, k) != v and not USED[k](r.state)}
        adapt_off = "adaptive_radius" in off
        o = r.options.replace(**off) if off else r.options
        refuse_unsplittable(o)
        self = cls.__new__(cls)
        self.__dict__.update(r.__dict__)
        self.options = o.replace(**options) if options else o
        if state is not None or adapt_off:       # a new Progressive (no adaptation): r's is left as it was
            self.progressive = Progressive(r.progressive.state if state is None else state, r.progressive.schedule,
                                           r.progressive.alpha, r.progressive.alpha_laplacian)
        if r.sensors is not None:                # the sensors read this renderer's options
            if state is not None and sensor_state is None:
                raise OptionError("attach: a scene with sensors needs sensor_state beside state (the sensors' "
                                  "sums start where the image's do)")
            self.sensors = r.sensors.bind(self, sensor_state)
            if self.sensors.state.passes != self.state.passes:
                raise OptionError(f"attach: the image's state has {self.state.passes} passes, the sensors' "
                                  f"{self.sensors.state.passes} (give both state and sensor_state)")
        self.log = list(r.log)
        self.client = client
        self._token = secrets.token_hex(4)
        self._payload = make_payload(self, _worker_threads(client))
        self._payload_future = None
        self._inflight: OrderedDict = OrderedDict()      # j0 -> [j1, future, attempt, submitted at]
        self._next = self.state.passes + 1
        self.failed_workers: dict[str, str] = {}
        self.blocks: list = list(blocks_done or [])        # merged: [j0, j1, worker]
        self.resubmitted = 0
        self._submissions = 0
        self._t_start = None
        self._elapsed0 = self.elapsed
        self._stored = self.group.stored                    # the host's pilot photons
        self._stages: dict = dict(self.group.stage_times())
        return self

    # where the work goes --------------------------------------------------------------------
    def workers(self) -> list[str]:
        return list(self.client.scheduler_info(n_workers=-1)["workers"])

    def _good_workers(self) -> list[str] | None:
        if not self.failed_workers:
            return None
        good = [w for w in self.workers() if w not in self.failed_workers]
        if not good:
            raise ClusterError("no worker can run the blocks: " + "; ".join(
                f"{w}: {why}" for w, why in self.failed_workers.items()))
        return good

    def _scatter(self):
        if self._payload_future is None or self._payload_future.status not in ("finished", "pending"):
            self._payload_future = self.client.scatter([self._payload], broadcast=True, hash=False)[0]
        return self._payload_future

    def _submit(self, j0: int, j1: int, attempt: int):
        self._submissions += 1                     # a new key each time: a failed key is not submitted again
        fut = self.client.submit(run_block, self._scatter(), j0, j1,
                                 key=f"ppm-block-{self._token}-{j0}-{j1}-s{self._submissions}",
                                 priority=self.priority(j0), workers=self._good_workers(), allow_other_workers=False,
                                 retries=0)
        self._inflight[j0] = [j1, fut, attempt, time.perf_counter()]

    def priority(self, j0: int) -> int:
        """Dask priority of block ``j0`` (higher first): the earliest block first, the one merged next."""
        return -j0

    def submit_order(self, ranges: list) -> list:
        """The order in which new blocks are submitted: pass order (a test reverses it)."""
        return ranges

    def _fill(self):
        n = self.window or max(2, 2 * len([w for w in self.workers() if w not in self.failed_workers]))
        new = []
        for j0, j1 in block_ranges(self._next, self.options.pass_cap, self.options.block_passes):
            if len(self._inflight) + len(new) >= n:
                break
            new.append((j0, j1))
            self._next = j1 + 1
        for j0, j1 in self.submit_order(new):
            self._submit(j0, j1, 0)

    def _failed(self, j0: int, awaited: int):
        """Block ``j0``'s task failed: a non-finite pass ends the render once the blocks before it
        are merged (``j0`` is the one ``awaited``); a worker that cannot run blocks is named and
        dropped; anything else is tried again, up to MAX_ATTEMPTS."""
        j1, fut, attempt, _ = self._inflight[j0]
        try:
            err = fut.exception(timeout=10) if fut.status == "error" else None
        except Exception as e:  # noqa: BLE001
            err = e
        if isinstance(err, NonFiniteError):
            if j0 == awaited:
                raise err
            return False
        if isinstance(err, WorkerSetupError):
            if err.worker not in self.failed_workers:
                self.failed_workers[err.worker] = err.why
                print(f"ppm-cl: {err}; the render goes on without it", file=sys.stderr)
        else:
            attempt += 1
            if attempt >= MAX_ATTEMPTS:
                raise ClusterError(f"block {j0}-{j1} failed {attempt} times, last: "
                                   f"{type(err).__name__ if err else fut.status}: {err}")
            log.warning("block %d-%d: %s (%s); running it again", j0, j1, fut.status, err)
        self.resubmitted += 1
        self._submit(j0, j1, attempt)
        return True

    def _await(self, j0: int):
        """Block ``j0``'s result (and seconds spent fetching it once done), handling failures of
        any block in flight as soon as they are seen."""
        from distributed import wait
        while True:
            pending = []
            for k in list(self._inflight):
                f = self._inflight[k][1]
                if f.status in ("error", "cancelled"):
                    if self._failed(k, j0):
                        pending.append(self._inflight[k][1])
                elif f.status != "finished":
                    pending.append(f)
            fut, submitted = self._inflight[j0][1], self._inflight[j0][3]
            if fut.status == "finished":
                t = time.perf_counter()
                res = fut.result()
                fetch = time.perf_counter() - t
                del self._inflight[j0]
                fut.release()
                return res, fetch, submitted
            if pending:
                try:
                    wait(pending, return_when="FIRST_COMPLETED", timeout=5)
                except TimeoutError:
                    pass
            else:                                      # lost: the scheduler is recomputing it
                time.sleep(0.05)

    # one block ------------------------------------------------------------------------------
    def step(self) -> dict:
        """Merge the next block in pass order (its passes run on the cluster) and return its log
        record: the usual pass record of its last pass, plus the block, its worker and its costs."""
        from .outputs import pass_record
        o, st = self.options, self.state
        if self._t_start is None:
            self._t_start = time.perf_counter()
        self._fill()
        j0 = st.passes + 1
        t0 = time.perf_counter()
        b, fetch, submitted = self._await(j0)
        t1 = time.perf_counter()
        merge_block(self, b)
        t2 = time.perf_counter()
        est, srec = self.pass_estimates()
        t3 = time.perf_counter()
        self._fill()                                   # the next blocks start while this one is logged
        self._stored += b["stored"]
        for k, v in b["stage_seconds"].items():
            self._stages[k] = self._stages.get(k, 0.0) + v
        j1 = b["j1"]
        r2, rl2 = st.r1_sq * schedule_factor(j1, o.alpha), st.rl1_sq * schedule_factor(j1, o.alpha_laplacian)
        self.elapsed = self._elapsed0 + time.perf_counter() - self._t_start
        rec = pass_record(self, est, r2, rl2, host=t3 - t1)
        rec["stage_seconds"] = {**self._stages, "host": t3 - t1}
        if est is not None:
            rec["stored_photons"] = self._stored
        if srec is not None:
            rec["sensors"] = srec
        rec["block"] = {"first": j0, "last": j1, "worker": b["worker"], "pid": b["pid"], "device": b["device"],
                        "finished": b["finished"],
                        "seconds": b["seconds"], "wait": t1 - t0, "latency": t1 - submitted, "fetch": fetch,
                        "merge": t2 - t1,
                        "estimate": t3 - t2, "bytes": block_bytes(b), "in_flight": len(self._inflight)}
        self.blocks.append([j0, j1, b["worker"]])
        self.log.append(rec)
        return rec

    def end(self) -> None:
        """Cancel every block in flight: none past the stop is merged."""
        futs = [v[1] for v in self._inflight.values()]
        self._inflight.clear()
        self._next = self.state.passes + 1
        if futs:
            self.client.cancel(futs)

    def cluster_info(self) -> dict:
        """For the metadata and the checkpoint: the blocks merged into the sums (first, last pass,
        worker), the block size, the workers, and those that could not run blocks."""
        try:
            workers = self.workers()
        except Exception:  # noqa: BLE001 - the cluster may be gone when the outputs are written
            workers = []
        return {"block_passes": self.options.block_passes, "blocks": [list(b) for b in self.blocks],
                "workers": workers, "failed_workers": dict(self.failed_workers),
                "resubmitted": self.resubmitted, "source_digest": source_digest()}


def _cpus() -> tuple[str, int]:
    return socket.gethostname(), cpu_count()


def _worker_threads(client) -> dict[str, int]:
    """PoCL threads per worker for each host: its cores over the workers it runs (applied by a
    worker whose environment does not set POCL_MAX_PTHREAD_COUNT itself)."""
    try:
        cpus = client.run(_cpus)
    except Exception:  # noqa: BLE001
        return {}
    per_host = Counter(h for h, _ in cpus.values())
    return {h: max(1, n // per_host[h]) for h, n in cpus.values()}


# --- the entry points (ppm_cl.run.render / resume with cluster=...) ------------------------------

def render(scene, output=None, device=None, *, cluster, checkpoint=None, reference=None, progress=False,
           handle_signals=False, **options):
    """:func:`ppm_cl.run.render` on a cluster: checks first (options, the per-pixel schedule, the
    outputs, the cluster spec), then the cluster, the scene's pilot pass on the host, the blocks."""
    from . import run
    from .outputs import OutputSet
    from .scene.format import load_scene
    from .scene.types import Scene
    parse_cluster(cluster)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    o = from_sources(sc.render_settings, sc.path, **options).splittable()   # 'auto': off what blocks cannot split
    refuse_unsplittable(o)
    files = OutputSet.for_output(output, checkpoint) if output is not None else None
    if files is not None:
        files.check()
    with Connection(cluster) as conn:
        r = ClusterRenderer.attach(Renderer(sc, o, device), conn.client)
        return run.run(r, files, reference=reference, progress=progress, handle_signals=handle_signals)


def resume(path, output=None, device=None, *, cluster, checkpoint=None, reference=None, progress=False,
           handle_signals=False, allow_changed_scene=False, **options):
    """:func:`ppm_cl.run.resume` on a cluster (this one or another: the checkpoint holds the merged
    sums and the blocks done, not where they ran)."""
    from . import checkpoint as ckpt
    from . import run
    from .outputs import OutputSet
    parse_cluster(cluster)
    files = OutputSet.for_output(output, checkpoint) if output is not None else None
    if files is not None:
        files.check()
    meta, _ = ckpt.read(path)
    r = ckpt.load(path, device=device, allow_changed_scene=allow_changed_scene, **options)
    refuse_unsplittable(r.options)
    with Connection(cluster) as conn:
        r = ClusterRenderer.attach(r, conn.client, blocks_done=meta.get("cluster", {}).get("blocks"))
        return run.run(r, files, reference=reference, progress=progress, handle_signals=handle_signals, resumed=True)


__all__ = ["ClusterRenderer", "ClusterError", "WorkerSetupError", "Connection", "render", "resume", "run_block",
           "block_sums", "merge", "merge_block", "serial_blocks", "block_ranges", "make_payload", "SUMMED"]
