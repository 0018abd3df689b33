"""Passes on a Dask cluster (ppm_cl.cluster), on a LocalCluster of 2 worker processes: the result
is bit-identical to the same blocks run one after another here, whatever the order the blocks
finish in; a worker killed mid-block changes nothing; a worker that cannot open its device is named
and the render goes on; Ctrl-C on the host and a resume on another cluster continue exactly;
the per-pixel schedule is refused. Sensors distribute like the image: bit-identical to the same
blocks run serially, equal to a single-process render to rounding, and a sensor-only render stops
by itself and writes the files a single-process one writes. Checkpoints on a cluster come at most
every checkpoint_seconds."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from ppm_cl import cluster, run  # noqa: E402
from ppm_cl.film import read_jsonl  # noqa: E402
from ppm_cl.options import OptionError  # noqa: E402
from ppm_cl.progressive import ProgressiveState  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SCENE = "scenes/smallppm.toml"
#: adaptive_radius and edge rays off: a cluster cannot split them, so the renders a cluster's are
#: compared with are the ones without ('auto' off; test_auto_options_are_off_on_a_cluster)
NOT_SPLIT = dict(adaptive_radius=False, edge_rays=0)
SMALL = dict(resolution=(48, 36), photons_per_pass=4000, seed=5, **NOT_SPLIT)
#: An area light over a sensor grid (its direct light sampled every pass) and an image of 24x24.
SENSORS, SENSORS_SMALL = "scenes/sensor-area.toml", dict(resolution=(24, 24), photons_per_pass=4000, seed=5,
                                                         **NOT_SPLIT)
CLI_SMALL = ["--resolution", "48x36", "--photons-per-pass", "4000", "--seed", "5"]


@pytest.fixture(scope="module")
def conn():
    c = cluster.Connection("local:2")
    yield c
    c.close()


@pytest.fixture(scope="module")
def base():
    """The host renderer (scene parsed, pilot pass run) every test starts its renders from."""
    return Renderer(SCENE, **SMALL)


@pytest.fixture(scope="module")
def sbase():
    """The host renderer of a scene with sensors and an image (sensor pilot run)."""
    return Renderer(SENSORS, **SENSORS_SMALL)


def fresh(base) -> ProgressiveState:
    return ProgressiveState.new(base.state.r1_sq, base.state.rl1_sq)


def fresh_sensors(base):
    """The sensors' ``sensor_state`` before the first pass (None without sensors)."""
    return base.sensors.initial_arrays() if base.sensors is not None else None


def serial(base, passes: int, block: int, sensors: bool = False):
    """The same blocks run one after another in this process, merged in order: the state (and
    with ``sensors`` the sensors too, as (state, SensorStats))."""
    keep, base.progressive.state = base.progressive.state, fresh(base)
    keep_sensors = base.sensors
    if keep_sensors is not None:
        base.sensors = keep_sensors.bind(base, fresh_sensors(base))
    try:
        st = cluster.serial_blocks(base, passes, block)
        return (st, base.sensors) if sensors else st
    finally:
        base.progressive.state, base.sensors = keep, keep_sensors


def on_cluster(base, conn, passes: int, block: int, cls=cluster.ClusterRenderer, output=None, **kw):
    r = cls.attach(base, conn.client, state=fresh(base), sensor_state=fresh_sensors(base), passes=passes,
                   block_passes=block, **kw)
    res = run.run(r, output)
    return r, res


def assert_same(a: ProgressiveState, b: ProgressiveState):
    for name, x in a.arrays().items():
        assert np.array_equal(x, b.arrays()[name]), name


def assert_same_sensors(a, b):
    """Two SensorStats' sums, and their per-point values and bounds, equal bit for bit."""
    assert_same(a.state, b.state)
    for name in a.SUMS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    pa, pb = a.points(), b.points()
    for name in ("E", "bound", "bias", "noise"):
        assert np.array_equal(getattr(pa, name), getattr(pb, name)), name


def blocks_of(log):
    return [(rec["block"]["first"], rec["block"]["last"]) for rec in log]


class LastFirst(cluster.ClusterRenderer):
    """Submits the window's blocks last first, at the lowest priority first: they finish out of pass order."""
    window = 4

    def priority(self, j0):
        return j0

    def submit_order(self, ranges):
        return ranges[::-1]


def test_bit_identical_to_the_same_blocks_run_serially_in_any_finishing_order(base, conn):
    ref = serial(base, 12, 3)
    r, res = on_cluster(base, conn, 12, 3)
    assert res.stop_reason == "passes" and blocks_of(res.log) == [(1, 3), (4, 6), (7, 9), (10, 12)]
    assert_same(r.state, ref)
    rev, res = on_cluster(base, conn, 12, 3, cls=LastFirst)
    finished = [rec["block"]["finished"] for rec in sorted(res.log, key=lambda x: x["block"]["first"])]
    assert finished != sorted(finished), "the blocks finished in pass order: the test did not test the order"
    assert_same(rev.state, ref)
    one = cluster.ClusterRenderer.attach(base, conn.client, state=fresh(base), passes=12, block_passes=3)
    one.window = 1                                            # one block at a time: one worker at a time
    run.run(one)
    assert_same(one.state, ref)
    assert len(res.log) == 4 and res.passes == 12 and r.state.emitted == 12 * SMALL["photons_per_pass"]

    # the check can fail: merging in another order (finishing order, say) changes the bits. Blocks
    # summed on the host in float64 show it; with the device's sums (the default) a block's sums
    # are float32 partial sums, whose float64 total over a few blocks is exact in any order
    hb = Renderer(SCENE, **SMALL, device_sums=False)
    for r in (hb, base):
        keep, r.progressive.state = r.progressive.state, fresh(r)
        try:
            b = [cluster.block_sums(r, r.state.r1_sq, r.state.rl1_sq, j, j + 2) for j in (1, 4, 7)]
        finally:
            r.progressive.state = keep
        in_order = (b[0]["sums"]["s_l"] + b[1]["sums"]["s_l"]) + b[2]["sums"]["s_l"]
        other = (b[0]["sums"]["s_l"] + b[2]["sums"]["s_l"]) + b[1]["sums"]["s_l"]
        assert np.array_equal(in_order, other) == (r is base)
        partial = serial(r, 9, 3)
        assert np.array_equal(partial.s_l, in_order)


@pytest.mark.parametrize("device_sums", [False, True])
def test_equal_to_a_single_process_render_up_to_rounding(base, conn, device_sums):
    """Each pass is the same on a worker (1 PoCL thread) as here; only the sums' grouping differs:
    blocks of 4 on the cluster, one run of 12 here (flushed at pass 8 with the device's sums).
    Summed on the host that is float64 regrouping (1e-12); with the device's float32 partial sums
    of 4 against 8 passes it is float32 rounding (2e-6 of a sum's largest value; measured
    ~1e-7)."""
    host = base if device_sums else Renderer(SCENE, **SMALL, device_sums=False)
    r, res = on_cluster(host, conn, 12, 4)
    keep, host.progressive.state = host.progressive.state, fresh(host)
    try:
        for _ in range(12):
            host.run_pass()
        single = host.state
        est_single = host.estimate()
    finally:
        host.progressive.state = keep
    tol = 2e-6 if device_sums else 1e-12
    for name, x in r.state.arrays().items():
        y = single.arrays()[name]
        scale = np.max(np.abs(y)) if np.ndim(y) else abs(y)
        assert np.allclose(x, y, rtol=tol, atol=tol * scale), name
    assert not all(np.array_equal(x, single.arrays()[n]) for n, x in r.state.arrays().items())   # grouped sums
    est = res.estimate
    assert np.allclose(est.radiance, est_single.radiance, rtol=1e-10 if not device_sums else 2e-6, atol=1e-12)
    assert np.allclose(est.bound, est_single.bound, rtol=1e-8 if not device_sums else 1e-4, atol=1e-10)


def test_auto_options_are_off_on_a_cluster(base, conn):
    """adaptive_radius and edge_rays left 'auto' are on in a single process, and a cluster, which
    cannot split them, runs without them: a renderer built with 'auto' attaches (before any block
    has adapted or marked a pixel) and renders the same bits as the explicitly plain renderer's
    serial blocks, and is itself left as it was; one whose blocks have already changed radii, or
    marked edge pixels, is refused by name. (Seen failing: with attach's 'auto' hand-off removed,
    the first attach raised; with the scale check removed, the adapted renderer attached.)"""
    auto = {k: v for k, v in SMALL.items() if k not in NOT_SPLIT}
    r_auto = Renderer(SCENE, **auto)
    assert r_auto.options.adaptive_radius is True and r_auto.progressive.adapt is not None
    assert r_auto.options.edge_rays == 4 and set(r_auto.auto_options) == set(NOT_SPLIT) | {"device_sums"}
    r, res = on_cluster(r_auto, conn, 6, 3)
    assert r.options.adaptive_radius is False and r.progressive.adapt is None and r.options.edge_rays == 0
    assert r_auto.options.adaptive_radius is True and r_auto.progressive.adapt is not None
    assert_same(r.state, serial(base, 6, 3))
    adapted = Renderer(SCENE, **auto, block_passes=2)
    for _ in range(4):
        adapted.step(record=False)
    assert np.any(adapted.state.scale != 1.0)
    with pytest.raises(OptionError, match="adaptive_radius"):
        cluster.ClusterRenderer.attach(adapted, conn.client)
    marked = Renderer(SCENE, **auto, adaptive_radius=False)
    marked.state.edge[:5] = 1.0                         # as a block end of a scene with an emitter in view
    with pytest.raises(OptionError, match="edge_rays = 4"):
        cluster.ClusterRenderer.attach(marked, conn.client)


def _allowed_failures(n, dask_scheduler=None):
    old, dask_scheduler.allowed_failures = dask_scheduler.allowed_failures, n
    return old


@pytest.mark.parametrize("rerun", ["scheduler", "host"])
def test_a_worker_killed_mid_block_changes_nothing(base, conn, rerun):
    """``scheduler``: Dask runs the dead worker's block again by itself; ``host``: the scheduler
    gives up on a task at its first worker death (KilledWorker) and the host resubmits the block."""
    ref = serial(base, 60, 20)
    old = conn.client.run_on_scheduler(_allowed_failures, 0) if rerun == "host" else None
    pids = conn.client.run(os.getpid)
    killed = {}

    def killer():          # SIGKILL the worker running block 21-40 or 41-60 a moment after it starts
        deadline = time.time() + 60
        while time.time() < deadline and not killed:
            for addr, keys in conn.client.processing().items():
                late = [k for k in keys if "-21-40-" in k or "-41-60-" in k]
                if late and addr in pids:
                    time.sleep(0.03)
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.update(addr=addr, pid=pids[addr], key=late[0])
                    return
            time.sleep(0.01)
    t = threading.Thread(target=killer)
    t.start()
    try:
        r, res = on_cluster(base, conn, 60, 20)
    finally:
        t.join()
        if old is not None:
            conn.client.run_on_scheduler(_allowed_failures, old)
    assert killed, "no worker was killed: the test did not test a fault"
    first = int(killed["key"].split("-")[-3])
    rec = next(x for x in res.log if x["block"]["first"] == first)
    assert rec["block"]["pid"] != killed["pid"]                # that block ran again, elsewhere
    assert blocks_of(res.log) == [(1, 20), (21, 40), (41, 60)]  # each block merged once
    assert r.state.passes == 60 and r.state.emitted == 60 * SMALL["photons_per_pass"]
    assert (r.resubmitted > 0) == (rerun == "host")
    assert_same(r.state, ref)
    conn.client.wait_for_workers(2, timeout=60)                 # the nanny restarted it


def test_a_worker_without_a_device_is_named_and_the_render_goes_on(base, conn):
    addr = conn.client.scheduler.address
    env = {**os.environ, "PPM_CL_DEVICE": "no-such-device", "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads", "1", "--no-nanny",
                          "--name", "broken"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        conn.client.wait_for_workers(3, timeout=60)
        r, res = on_cluster(base, conn, 12, 2)
        bad = [w for w in r.failed_workers]
        assert len(bad) == 1 and "no-such-device" in r.failed_workers[bad[0]], r.failed_workers
        assert all(rec["block"]["worker"] != bad[0] for rec in res.log)
        assert res.info["cluster"]["failed_workers"] == r.failed_workers
        assert_same(r.state, serial(base, 12, 2))
    finally:
        p.kill()
        p.wait()


def test_workers_with_other_sources_are_refused_by_name(base, conn, monkeypatch):
    monkeypatch.setattr(cluster, "source_digest", lambda: "0123456789abcdef")     # the host's, now other
    with pytest.raises(cluster.ClusterError, match="no worker can run the blocks") as err:
        on_cluster(base, conn, 4, 2)
    msg = str(err.value)
    assert msg.count("but the host 0.1.0 (sources 0123456789abcdef)") == len(conn.client.scheduler_info()["workers"])


def test_the_per_pixel_schedule_and_bad_specs_are_refused_before_any_work():
    with pytest.raises(OptionError, match="pass j needs pass j - 1"):
        run.render(SCENE, cluster="local:2", radius_schedule="per-pixel", **SMALL)
    for bad in ("local:0", "local", "8786", "host:8786"):
        with pytest.raises(OptionError, match="expected local:N"):
            run.render(SCENE, cluster=bad, **SMALL)


def test_resume_on_another_cluster_continues_bit_identically(base, conn, tmp_path):
    r, res = on_cluster(base, conn, 6, 3)
    run.write_outputs(r, run.OutputSet.for_output(tmp_path / "a.exr"), res.stop_reason)
    meta = json.loads(str(np.load(tmp_path / "a.ckpt.npz")["__meta__"]))
    assert meta["cluster"]["blocks"] == [[1, 3, res.log[0]["block"]["worker"]], [4, 6, res.log[1]["block"]["worker"]]]
    out = cluster.resume(tmp_path / "a.ckpt.npz", tmp_path / "b.exr", cluster=conn.client, passes=12)
    assert out.passes == 12 and [(x["block"]["first"], x["block"]["last"]) for x in out.log] == [(7, 9), (10, 12)]
    got = ProgressiveState.from_arrays(np.load(tmp_path / "b.ckpt.npz"))
    assert_same(got, serial(base, 12, 3))


def test_cli_ctrl_c_then_resume_stops_by_itself_with_every_file(tmp_path, base):
    """The issue's command at a small size: interrupted by Ctrl-C (SIGINT to the whole process
    group, as a terminal sends it), resumed on a new local:2 cluster, it stops at the error target
    and writes the set a single-process render writes, its log one line per block."""
    exr = tmp_path / "s.exr"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    common = ["--cluster", "local:2", "--relative", "--target", "bound", "--max-flagged", "0.2", "-q"]
    p = subprocess.Popen([sys.executable, "-m", "ppm_cl.cli", "render", SCENE, "-o", str(exr), *CLI_SMALL,
                          "--block-passes", "4", "--error", "0.01", *common], cwd=ROOT, env=env,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    jsonl = tmp_path / "s.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and p.poll() is None:
        if jsonl.is_file() and len(jsonl.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    os.killpg(p.pid, signal.SIGINT)
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 130, err
    assert "KeyboardInterrupt" not in err, err               # the workers ignore the terminal's Ctrl-C
    stopped = len(read_jsonl(jsonl)) - 1
    q = subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", "--resume", str(tmp_path / "s.ckpt.npz"),
                        "-o", str(exr), "--error", "0.2", *common], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=300)
    assert q.returncode == 0 and any(line.startswith("error: ") for line in q.stderr.splitlines()), q.stderr
    assert "Port 8787" not in q.stderr, q.stderr
    assert sorted(f.name for f in tmp_path.iterdir()) == ["s.ckpt.npz", "s.exr", "s.json", "s.jsonl", "s.png"]
    recs = read_jsonl(jsonl)
    assert "header" in recs[0] and len(recs) - 1 > stopped
    assert [(x["block"]["first"], x["block"]["last"]) for x in recs[1:]] == \
        [(j, j + 3) for j in range(1, recs[-1]["pass"], 4)]
    assert recs[-1]["error"]["mean"] <= 0.2 and all(x["error"]["mean"] > 0.2 for x in recs[stopped + 1:-1])
    got = ProgressiveState.from_arrays(np.load(tmp_path / "s.ckpt.npz"))
    assert_same(got, serial(base, recs[-1]["pass"], 4))
    meta = json.loads((tmp_path / "s.json").read_text())
    assert meta["cluster"]["block_passes"] == 4 and meta["passes"] == recs[-1]["pass"]


# --- sensors -------------------------------------------------------------------------------------

def test_sensors_bit_identical_to_the_same_blocks_run_serially_in_any_finishing_order(sbase, conn):
    ref, ref_sensors = serial(sbase, 12, 3, sensors=True)
    for cls in (cluster.ClusterRenderer, LastFirst):
        r, res = on_cluster(sbase, conn, 12, 3, cls=cls)
        assert res.stop_reason == "passes" and blocks_of(res.log) == [(1, 3), (4, 6), (7, 9), (10, 12)]
        assert all("error" in rec["sensors"] for rec in res.log[1:])     # a sensor record per merged block
        assert_same(r.state, ref)
        assert_same_sensors(r.sensors, ref_sensors)
        assert r.sensors.state.passes == 12 and r.sensors.state.emitted == 12 * SENSORS_SMALL["photons_per_pass"]
        assert sbase.sensors.state.passes == 0 and r.sensors.r is r       # the host's sensors: its own sums
    finished = [rec["block"]["finished"] for rec in sorted(res.log, key=lambda x: x["block"]["first"])]
    assert finished != sorted(finished), "the blocks finished in pass order: the test did not test the order"


def test_sensors_equal_a_single_process_render_up_to_rounding(sbase, conn):
    """The sensors' sums, values and bounds of a cluster render agree with a pass-by-pass
    single-process render of the same passes to rounding (only the grouping of the sums differs)."""
    r, res = on_cluster(sbase, conn, 12, 4)
    single = Renderer(SENSORS, passes=12, **SENSORS_SMALL)
    for _ in range(12):
        single.step()
    a, b = r.sensors, single.sensors
    for name, x in a.state.arrays().items():
        y = b.state.arrays()[name]
        scale = np.max(np.abs(y)) if np.ndim(y) else abs(y)
        assert np.allclose(x, y, rtol=1e-12, atol=1e-12 * scale), name
    for name in a.SUMS:
        assert np.allclose(getattr(a, name), getattr(b, name), rtol=1e-12), name
    assert not np.array_equal(a.state.s_ll, b.state.s_ll)                  # grouped sums: not the same bits
    pa, pb = a.points(), b.points()
    assert np.all(np.isfinite(pa.E)) and np.all(np.isfinite(pa.bound)) and pa.E.mean() > 0
    assert np.allclose(pa.E, pb.E, rtol=1e-10) and np.allclose(pa.bound, pb.bound, rtol=1e-8)
    sa, sb = res.log[-1]["sensors"], single.log[-1]["sensors"]
    assert sa["crossings"] == sb["crossings"] and np.isclose(sa["error"]["max"], sb["error"]["max"], rtol=1e-8)
    assert np.isclose(a.summary(0)["E_avg"]["bound"], b.summary(0)["E_avg"]["bound"], rtol=1e-8)


def test_sensor_only_render_stops_by_itself_and_writes_a_single_process_renders_files(conn, tmp_path):
    """--no-image on the cluster: the sensors' target is evaluated after each merged block, the
    stop is the first block that meets it, and the files are those of a single-process render,
    the checkpoint's sensor sums those of the same blocks run serially."""
    kw = dict(image=False, error=0.12, relative=True, metric="max", photons_per_pass=4000, seed=5, block_passes=2)
    res = cluster.render(SENSORS, tmp_path / "c" / "s", cluster=conn.client, **kw)
    one = run.render(SENSORS, tmp_path / "one" / "s", **kw)
    assert res.stop_reason == one.stop_reason == "error", (res.verdict, one.verdict)
    assert sorted(res.files) == sorted(one.files) and not res.failed
    assert sorted(f.name for f in (tmp_path / "c").iterdir()) == sorted(f.name for f in (tmp_path / "one").iterdir())
    errors = [rec["sensors"]["error"]["max"] for rec in res.log]
    assert errors[-1] <= 0.12 and all(e > 0.12 for e in errors[1:-1])     # the first block that meets it
    assert blocks_of(res.log) == [(j, j + 1) for j in range(1, res.passes, 2)]
    base = Renderer(SENSORS, **kw)
    _, ref = serial(base, res.passes, 2, sensors=True)
    assert ref.record()["error"]["max"] <= 0.12 < serial(base, res.passes - 2, 2, sensors=True)[1].record()["error"]["max"]
    with np.load(tmp_path / "c" / "s.ckpt.npz") as z:
        for name, x in ref.arrays().items():
            assert np.array_equal(z[f"sensor__{name}"], x), name
        assert int(z["passes"]) == res.passes and z["r1_sq"].shape == (1,)       # the image: one placeholder pixel
    summ = json.loads((tmp_path / "c" / "s.plane.json").read_text())
    assert summ["passes"] == res.passes and summ["E_min"]["low"] <= summ["E_min"]["value"] <= summ["E_min"]["high"]
    assert res.log[-1]["block"]["bytes"] < 30_000                      # no image sums to speak of on the wire


def test_cluster_checkpoints_at_most_every_checkpoint_seconds(base, conn, tmp_path, monkeypatch):
    """Every block crosses a multiple of checkpoint_every = 2; with checkpoint_seconds = 0 each
    writes the checkpoint, with an hour none does (only the final one is written)."""
    from ppm_cl import checkpoint as ckpt
    saves = []
    real = ckpt.save
    monkeypatch.setattr(ckpt, "save", lambda r, path, compress=True: saves.append(compress) or real(r, path, compress))
    on_cluster(base, conn, 8, 2, output=tmp_path / "a.exr", checkpoint_every=2, checkpoint_seconds=0)
    assert saves == [False] * 4 + [True]
    saves.clear()
    on_cluster(base, conn, 8, 2, output=tmp_path / "b.exr", checkpoint_every=2, checkpoint_seconds=3600)
    assert saves == [True]
