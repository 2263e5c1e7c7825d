"""A fake PX4 flight stack following PX4's simulator handshake: it connects to sim-bridge
on TCP (4560 + instance, here a free port), sends a heartbeat first, then answers every
sensor batch with HIL_ACTUATOR_CONTROLS in lockstep, and flies a hover."""

from __future__ import annotations

import os
from pathlib import Path

from conftest import px4_like_client

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "missions" / "paper.toml"


def test_fake_px4_hovers_on_sim_bridge_over_tcp():
    with px4_like_client(PAPER, "--duration", "4", "--no-gcs") as (proc, sock, mav):
        m, g, f_full = 0.55, 9.81, 20.0  # paper-quad.toml
        z_ref, sensors, alts, last_us = 2.0, 0, [], -1
        while True:
            data = sock.recv(65536)
            if not data:
                break
            for msg in mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if kind == "HIL_SENSOR":
                    sensors += 1
                    assert msg.fields_updated == 0b1_1010_0000_0000 | 0b1_1111_1111  # accel, gyro, mag, baro 9, 11, 12
                if kind != "HIL_STATE_QUATERNION":
                    continue
                assert msg.time_usec > last_us  # stamped with simulated time, advancing
                last_us = msg.time_usec
                z = (msg.alt - 488_000) / 1000.0  # mm AMSL → m above home
                vz = -msg.vz / 100.0  # cm/s down → m/s up
                alts.append(z)
                thrust = m * (g + 4.0 * (z_ref - z) - 3.0 * vz)  # a PD altitude hold
                u = min(max(thrust / 4.0 / f_full, 0.0), 1.0)
                sock.sendall(mavlink.MAVLink_hil_actuator_controls_message(
                    msg.time_usec, [u] * 4 + [0.0] * 12, 128, 1).pack(mav))  # fmt: skip
        assert proc.wait(timeout=30) == 0, proc.stderr.read()
    assert sensors == len(alts) == 1001  # one batch per 4 ms interval over 4 s
    assert abs(alts[-1] - z_ref) < 0.05 and max(alts) < 2.6
