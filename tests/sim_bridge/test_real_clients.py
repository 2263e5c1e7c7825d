"""Real MAVLink clients against sim-bridge's vehicle face: MAVProxy (headless, --daemon)
and MAVSDK-Python 4.x (native binding, no server process)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path

from conftest import free_port

from companion.mission.udp_runner import sim_bridge_process
from quadmodel.schema import load_mission

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"


def mavproxy() -> str:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    assert Path(exe).exists(), "MAVProxy is not installed: run `make test` (it installs it with --no-deps)"
    return exe


def test_mavproxy_reports_the_vehicle(tmp_path):
    gport = free_port()
    ms = load_mission(PAPER)
    with sim_bridge_process(ms, gcs=("127.0.0.1", gport), peer_timeout_s=8.0) as (proc, _):
        try:
            out = subprocess.run(
                [sys.executable, mavproxy(), f"--master=udpin:127.0.0.1:{gport}", "--daemon", "--non-interactive",
                 f"--state-basedir={tmp_path}", "--cmd=set heartbeat 0"],
                capture_output=True, text=True, timeout=5, env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )  # fmt: skip
            text = out.stdout + out.stderr
        except subprocess.TimeoutExpired as e:  # a daemon runs until stopped; what it said is what we check
            text = (e.stdout or b"").decode() + (e.stderr or b"").decode()
        proc.kill()
    assert "Detected vehicle 1:1 on link 0" in text, text
    assert "online system 1" in text
    assert "MANUAL" in text  # the PX4 custom mode it decoded from the heartbeat


def test_mavsdk_connects_and_reads_position(tmp_path):
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.telemetry import Telemetry

    from companion.modes.direct import run_direct

    gport = free_port()
    ms = replace(load_mission(PAPER), duration_s=6.0)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{gport}") == ConnectionResult.SUCCESS
        with sim_bridge_process(ms, gcs=("127.0.0.1", gport)) as (_, port):
            system = sdk.first_autopilot(timeout_s=10.0)
            assert system is not None, "MAVSDK found no autopilot"
            tel = Telemetry(system)
            seen: list[float] = []
            lock = threading.Lock()

            def on_position(pos, _):
                with lock:
                    seen.append(pos.relative_altitude_m)

            tel.subscribe_position(on_position)
            run_direct(ms, "improved", ("127.0.0.1", port), str(tmp_path / "s.tlog"))
            last = tel.position()
    finally:
        sdk.destroy()
    with lock:
        assert len(seen) >= 20
        assert max(seen) > 5.0  # climbing toward h_d = 9 m
    assert abs(last.latitude_deg - 47.397742) < 1e-3 and abs(last.longitude_deg - 8.545594) < 1e-3
