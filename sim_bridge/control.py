"""sim-bridge's control port (`--control udp:HOST:PORT`): what the program that flies the
mission tells the simulator, beside the flight stack's own link.

- COMMAND_LONG 31010 (MAV_CMD_USER_1), param1 = the simulated ms of mission t = 0: an
  autopilot boots and takes off first, so the faults and disturbances start there
  (engine.set_epoch). Answered with a COMMAND_ACK.
- COMMAND_LONG 31011 (MAV_CMD_USER_2), param1 = the newest vehicle time the client has
  processed (ms), param2 = 1 to be waited for, 0 to release. Not answered (sent at the
  client's message rate).

Why the second: a companion flying PX4 or ArduPilot in OFFBOARD/GUIDED is outside the
lockstep (it talks to the autopilot, not to the simulator), so a lockstep running faster
than the companion can follow leaves its setpoints behind the vehicle (at 5.8× on 2 cores
they arrived 0.45 s late and the vehicle hit an obstacle). While the client asks to be
waited for, the simulator steps no further than `lead_s` of simulated time past what the
client has processed: the companion becomes part of the lockstep, the real-time factor
drops to what the slowest of the three processes can do, and the mission flown is the
same at any machine load. A client that stops reporting does not hang the simulator: one
wait lasts at most `wait_wall_s` of wall time (counted), then stepping goes on unpaced until
the client reports a newer time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

from mavio.link import UdpEndpoint, mavlink

MAV_CMD_MISSION_EPOCH = 31010
MAV_CMD_CLIENT_CLOCK = 31011
CONTROL_SYSTEM, CONTROL_COMPONENT = 1, 200


@dataclass
class GateStats:
    waits: int = 0  # intervals that waited for the client
    wait_s: float = 0.0  # wall time spent waiting
    timeouts: int = 0  # waits given up after wait_wall_s

    def as_dict(self) -> dict:
        return {"waits": self.waits, "wait_s": round(self.wait_s, 3), "timeouts": self.timeouts}


class ControlPort:
    def __init__(self, bind: tuple[str, int], set_epoch, log=None, lead_s: float = 0.05,
                 wait_wall_s: float = 0.25) -> None:  # fmt: skip
        self.ep = UdpEndpoint(CONTROL_SYSTEM, CONTROL_COMPONENT, bind=bind)
        self.ep.lock_peer = False
        self.set_epoch = set_epoch
        self.log = log or (lambda s: None)
        self.lead_s = lead_s
        self.wait_wall_s = wait_wall_s
        self.client_s = -math.inf  # newest vehicle time the client has processed
        self.gating = False
        self._stalled_at: float | None = None  # client_s when a wait timed out: no more waits until it moves
        self.stats = GateStats()

    def poll(self, timeout_s: float = 0.0) -> None:
        """Everything queued (the first datagram waited for up to timeout_s): one recv reads
        one datagram, and the clock reports come at the client's message rate."""
        batch = self.ep.recv(timeout_s)
        while batch:
            self._handle(batch)
            batch = self.ep.recv(0.0)

    def _handle(self, msgs: list) -> None:
        for msg in msgs:
            if msg.get_type() != "COMMAND_LONG":
                continue
            if msg.command == MAV_CMD_MISSION_EPOCH:
                epoch = msg.param1 * 1e-3
                ok = math.isfinite(epoch) and epoch >= 0.0
                if ok:
                    self.set_epoch(epoch)
                    self.log(f"sim-bridge: mission t = 0 at simulated {epoch:.3f} s")
                self.ep.send(mavlink.MAVLink_command_ack_message(
                    msg.command, 0 if ok else 2, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))  # fmt: skip
            elif msg.command == MAV_CMD_CLIENT_CLOCK and math.isfinite(msg.param1):
                self.client_s = max(self.client_s, msg.param1 * 1e-3)
                gate = msg.param2 >= 0.5
                if gate != self.gating:
                    self.gating = gate
                    self.log(f"sim-bridge: {'pacing to' if gate else 'released by'} the client at its "
                             f"{self.client_s:.3f} s")  # fmt: skip

    def hold(self, sim_s: float) -> None:
        """Before stepping past sim_s: wait while the client, asking to be waited for, is
        more than lead_s behind."""
        if not self.gating or sim_s <= self.client_s + self.lead_s:
            return
        self.poll()
        if not self.gating or sim_s <= self.client_s + self.lead_s or self._stalled_at == self.client_s:
            return
        t0 = time.perf_counter()
        self.stats.waits += 1
        while self.gating and sim_s > self.client_s + self.lead_s:
            left = self.wait_wall_s - (time.perf_counter() - t0)
            if left <= 0.0:  # the client is not coming (or waits on something only the simulator makes)
                self.stats.timeouts += 1
                self._stalled_at = self.client_s
                break
            self.poll(min(left, 0.02))
        self.stats.wait_s += time.perf_counter() - t0

    def close(self) -> None:
        self.ep.close()


class ControlClient:
    """The client's side: the mission epoch (acknowledged) and its clock (fire and forget)."""

    def __init__(self, port: int, host: str = "127.0.0.1") -> None:
        self.ep = UdpEndpoint(1, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, bind=(host, 0), peer=(host, port))
        self.gate = False  # ask the simulator to wait for this client
        self._sent_s = -math.inf
        self._sent_gate = False
        self._sent_wall = 0.0

    def epoch(self, t0_s: float, timeout_s: float = 5.0) -> bool:
        """Mission t = 0 at vehicle time t0_s; True once acknowledged, False if refused. Raises
        TimeoutError without an answer."""
        cmd = mavlink.MAVLink_command_long_message(CONTROL_SYSTEM, CONTROL_COMPONENT, MAV_CMD_MISSION_EPOCH, 0,
                                                   round(t0_s * 1000.0), 0, 0, 0, 0, 0, 0)  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.ep.send(cmd)
            for msg in self.ep.recv(0.3):
                if msg.get_type() == "COMMAND_ACK" and msg.command == MAV_CMD_MISSION_EPOCH:
                    return msg.result == 0
        raise TimeoutError(f"no answer from sim-bridge's control port within {timeout_s:g} s")

    def clock(self, vehicle_s: float, every_s: float = 0.01) -> None:
        """The newest vehicle time processed: sent when it moved by every_s, the gate flag
        changed, or 0.1 s of wall time passed."""
        now = time.monotonic()
        if (vehicle_s < self._sent_s + every_s and self.gate == self._sent_gate
                and now - self._sent_wall < 0.1):  # fmt: skip
            return
        self._sent_s, self._sent_gate, self._sent_wall = vehicle_s, self.gate, now
        self.ep.send(mavlink.MAVLink_command_long_message(CONTROL_SYSTEM, CONTROL_COMPONENT, MAV_CMD_CLIENT_CLOCK,
                                                          0, vehicle_s * 1000.0, 1.0 if self.gate else 0.0,
                                                          0, 0, 0, 0, 0))  # fmt: skip

    def close(self) -> None:
        self.ep.close()
