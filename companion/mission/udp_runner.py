"""Fly a mission over MAVLink: sim-bridge as a subprocess in lockstep on a loopback UDP
port, the companion in direct mode in this process; then score it like an in-process run
from the companion's log and the simulator's truth log."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from companion.mission.runner import collision_events
from companion.modes.direct import run_direct
from companion.modes.record import SLICES, RunLog, RunResult
from quadmodel.frames import quat_to_euler
from quadmodel.mission import Mission
from quadmodel.world import Collision


class LinkRunError(Exception):
    pass


@contextmanager
def sim_bridge_process(mission: Mission, truth_path: str | Path | None = None, timeout_s: float = 600.0,
                       gcs: tuple[str, int] | None = None, peer_timeout_s: float = 10.0,
                       speed: float | None = None, signing_key: str | None = None,
                       playout: bool = False):  # fmt: skip
    """`sim-bridge serve` for this mission on a free loopback port; yields (process, port)
    and makes sure it is gone afterwards."""
    cmd = [sys.executable, "-m", "sim_bridge.cli", "serve", mission.source, "--port", "0",
           "--seed", str(mission.seed), "--duration", repr(mission.duration_s)]  # fmt: skip
    if truth_path is not None:
        cmd += ["--truth-log", str(truth_path)]
    cmd += ["--gcs", f"udp:{gcs[0]}:{gcs[1]}"] if gcs else ["--no-gcs"]
    cmd += ["--peer-timeout", repr(peer_timeout_s)]
    if speed is not None:
        cmd += ["--speed", repr(speed)]
    if signing_key is not None:
        cmd += ["--signing-key", str(signing_key)]
    if playout:
        cmd += ["--playout"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        if "lockstep on udp" not in line:
            err = proc.stderr.read() if proc.stderr else ""
            raise LinkRunError(f"sim-bridge did not start: {(err or line).strip()}")
        yield proc, int(line.rsplit(" ", 1)[1])
    except BaseException:
        stop(proc)
        raise
    finally:
        if proc.poll() is None:
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def stop(proc: subprocess.Popen, grace_s: float = 1.5) -> int:
    """SIGTERM, then SIGKILL after grace_s: sim-bridge writes its truth log on SIGTERM."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def run_mission_udp(mission: Mission, variant: str = "improved", tlog_path: str | None = None,
                    timeout_s: float = 600.0, progress=None, speed: float | None = None,
                    signing_key: str | None = None, proxy: dict | None = None, during=None,
                    failsafe=None, latency_budget_s: float | None = None) -> RunResult:  # fmt: skip
    """signing_key: a key file; both ends sign and check every packet. proxy: UdpProxy
    arguments (loss, jitter, outage) to put a bad link between the two; during(proxy) is
    called in a thread while the mission flies (to inject traffic). latency_budget_s:
    delay compensation (companion.estimation.predictor) in real time, with sim-bridge's playout."""
    if latency_budget_s is not None and speed is None:
        raise ValueError("a latency budget needs real-time mode (a speed)")
    key = None
    if signing_key is not None:
        from mavio.link import load_signing_key

        key = load_signing_key(signing_key)
    with tempfile.TemporaryDirectory(prefix="apf-ftc-") as tmp:
        truth_path = Path(tmp) / "truth.npz"
        t0 = time.perf_counter()
        with sim_bridge_process(mission, truth_path, timeout_s, speed=speed, signing_key=signing_key,
                                playout=latency_budget_s is not None) as (proc, port):  # fmt: skip
            direct = {"progress": progress, "signing_key": key, "failsafe": failsafe,
                      "latency_budget_s": latency_budget_s}  # fmt: skip
            if proxy is None:
                res = run_direct(mission, variant, ("127.0.0.1", port), tlog_path, **direct)
            else:
                res = _through_proxy(mission, variant, port, tlog_path, proxy, during, direct)
            if res.interrupted:
                stop(proc)
            rc = proc.wait(timeout=timeout_s)
            if rc != 0 and not res.interrupted:
                raise LinkRunError(f"sim-bridge exited {rc}: {proc.stderr.read().strip() if proc.stderr else ''}")
        if not truth_path.exists():
            raise LinkRunError("sim-bridge stopped before writing its truth log")
        wall = time.perf_counter() - t0
        with np.load(truth_path) as z:
            truth = {k: z[k] for k in z.files}
    r = merge(mission.variant(variant), variant, res, truth, wall)
    r.tlog = tlog_path
    r.interrupted = res.interrupted
    return r


def _through_proxy(mission, variant, port, tlog_path, proxy, during, direct):
    import threading

    from sim_bridge.netem import UdpProxy

    with UdpProxy(("127.0.0.1", port), **proxy) as px:
        th = threading.Thread(target=during, args=(px,), daemon=True) if during else None
        if th:
            th.start()
        res = run_direct(mission, variant, ("127.0.0.1", px.port), tlog_path, **direct)
        if th:
            th.join(timeout=30)
        res.link["proxy"] = {"forwarded": px.stats.forwarded, "dropped": px.stats.dropped,
                             "injected": px.stats.injected, "outages": px.stats.outages}  # fmt: skip
    return res


def merge(ms: Mission, variant: str, res, truth: dict, wall: float) -> RunResult:
    data = np.array(res.rows, dtype=float) if res.rows else np.zeros((0, SLICES["tick_s"].stop))
    # each companion row joins the simulator's row of the same time (a lost state has no row;
    # a delay-compensated row is the slot it commands)
    tt = np.rint(np.asarray(truth["t"]) * 1e6).astype(np.int64)
    rt = np.rint(data[:, 0] * 1e6).astype(np.int64)
    idx = np.minimum(np.searchsorted(tt, rt), max(len(tt) - 1, 0))
    keep = (tt[idx] == rt) if len(tt) else np.zeros(len(rt), bool)
    data, idx = data[keep], idx[keep]
    x = truth["x"][idx]
    if len(data):
        data[:, SLICES["p"]] = x[:, 0:3]
        data[:, SLICES["v"]] = x[:, 3:6]
        data[:, SLICES["euler"]] = [quat_to_euler(tuple(q)) for q in x[:, 6:10].tolist()]
        data[:, SLICES["f_act"]] = truth["f_act"][idx]
        data[:, SLICES["plant_saturated"]] = truth["plant_saturated"][idx, None]
    meta = json.loads(str(truth["meta"]))
    collisions = [Collision(c["t"], c["obstacle"], tuple(c["position"])) for c in meta["collisions"]]
    events = list(res.events) + collision_events(collisions)
    events.sort()
    impacts = [tuple(i) for i in meta["impacts"]]
    r = RunResult(ms, variant, RunLog(data), collisions, impacts, wall, res.reanchors, res.completed, events)
    r.link = {"simulator": meta, "companion": res.link}
    return r
