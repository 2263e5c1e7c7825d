"""sim-bridge's PX4-simulator-API server over UDP, in lockstep: one control interval of
physics per HIL_ACTUATOR_CONTROLS, the next sensor batch stamped with simulated time.

Per interval it sends HIL_SENSOR, HIL_GPS (10 Hz), LOCAL_POSITION_NED and
ATTITUDE_QUATERNION (the measured state, float32) and finally HIL_STATE_QUATERNION
(truth), which closes the batch. Motors are driven while HIL_ACTUATOR_CONTROLS has the
armed bit (mode & 128). At the end it writes the truth log the mission runner scores.

Real-time mode (`speed`) paces the intervals by the wall clock and keeps the last
commands when none came in time. With `playout` on, a command's time_usec is the
simulated time it is to be applied at (a companion with a latency budget stamps it
ahead): it is held until then, and each interval applies the newest command that is due
(a playout buffer, so a jittery link gives a fixed delay). Off, time_usec is the time of
the state answered, as PX4 sends it.
"""

from __future__ import annotations

import json
import math
import time
from array import array
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavio import loopprof
from mavio.link import TcpServerEndpoint, UdpEndpoint
from mavio.wire import decode_commands
from quadmodel.mission import Mission
from sim_bridge import px4_api
from sim_bridge.control import MAV_CMD_MISSION_EPOCH, ControlPort  # noqa: F401 (re-exported)
from sim_bridge.engine import SimEngine
from sim_bridge.hil_sensors import HilSensors
from sim_bridge.vehicle_face import VehicleFace

MODE_ARMED = 128  # HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG_SAFETY_ARMED
FLAG_LOCKSTEP = 1  # HIL_ACTUATOR_CONTROLS.flags bit 0
GPS_PERIOD_US = 100_000  # 10 Hz
RESEND_S = 0.2  # lockstep: repeat an unanswered batch this often (a healthy loopback answers in µs)
PLAYOUT_MAX_AHEAD_US = 1_000_000  # playout: a command stamped further ahead is not one of a sane peer
FINAL_REPEATS = 4  # real time: the last batch goes out this many more times (nothing answers it)
FINAL_REPEAT_S = 0.01
CONTROL_POLL_INTERVALS = 25  # the control port is read this often (0.1 s of simulated time at 250 Hz)


class PeerTimeout(Exception):
    pass


@dataclass
class PlayoutStats:
    """What the playout buffer did with the commands that reached it."""

    buffered: int = 0  # commands accepted into the buffer
    applied: int = 0  # commands applied (each from its own interval on, until a newer one)
    late: int = 0  # applied after their stamped time (they came after it)
    superseded: int = 0  # due, but a newer due one was applied instead
    duplicates: int = 0  # a stamp already buffered, applied or superseded (a repeated send)
    stale: int = 0  # older than the command in force, and new: rejected
    held: int = 0  # intervals with no command stamped for them: the one in force was kept

    def as_dict(self) -> dict:
        return {"buffered": self.buffered, "applied": self.applied, "late": self.late,
                "superseded": self.superseded, "duplicates": self.duplicates, "stale": self.stale,
                "held": self.held}  # fmt: skip


class PlayoutBuffer:
    """Commands held until the simulated time they are stamped for (pure). The rule: each
    interval applies the newest command due by its start; a command older than the one
    in force is stale, whenever it arrives."""

    def __init__(self, max_ahead_us: int = PLAYOUT_MAX_AHEAD_US, remember: int = 256) -> None:
        self.max_ahead_us = max_ahead_us
        self.pending: dict[int, object] = {}  # stamp → message, not yet due
        self.current = None  # the command in force
        self.current_usec = -1
        self.stats = PlayoutStats()
        # stamps already taken out of the buffer: a repeat of one is a duplicate, not stale
        self._done: deque[int] = deque(maxlen=remember)
        self._done_set: set[int] = set()

    def offer(self, msg, now_usec: int) -> str | None:
        """A checked command arrives while the simulator is at now_usec: None if kept
        (or a harmless duplicate), else why it was refused."""
        us = msg.time_usec
        st = self.stats
        if us == self.current_usec or us in self.pending or us in self._done_set:
            st.duplicates += 1
            return None
        if us < self.current_usec:
            st.stale += 1
            return "stale"
        if us > now_usec + self.max_ahead_us:
            return "ahead"
        self.pending[us] = msg
        st.buffered += 1
        return None

    def due(self, now_usec: int):
        """The command for the interval starting at now_usec (None before the first)."""
        st = self.stats
        ready = [us for us in self.pending if us <= now_usec]
        if ready:
            newest = max(ready)
            st.superseded += len(ready) - 1
            done, seen = self._done, self._done_set
            for us in sorted(ready):
                msg = self.pending.pop(us)
                if len(done) == done.maxlen:
                    seen.discard(done[0])
                done.append(us)
                seen.add(us)
                if us == newest:
                    self.current, self.current_usec = msg, us
            st.applied += 1
            if newest < now_usec:
                st.late += 1
        if self.current_usec != now_usec:
            st.held += 1
        return self.current


class TruthLog:
    """What the simulator saw, per interval: the truth at the start of the interval, the
    thrusts applied over it, ρ and saturation. Flat float arrays (8 bytes a value, not a
    boxed float in a list) and kept only when a truth log is to be written, so a long
    flight does not grow sim-bridge's memory; the interval count is kept either way."""

    def __init__(self, keep: bool = True) -> None:
        self.keep = keep
        self.n_states = 0
        self.n_steps = 0
        self.t, self.x = array("d"), array("d")  # x: 13 per interval (p, v, q, ω)
        self.f_act, self.rho, self.plant_saturated = array("d"), array("d"), array("d")

    def state(self, t: float, x: tuple[float, ...]) -> None:
        self.n_states += 1
        if self.keep:
            self.t.append(t)
            self.x.extend(x)

    def step(self, f_act, rho, saturated: bool) -> None:
        self.n_steps += 1
        if self.keep:
            self.f_act.extend(f_act)
            self.rho.extend(rho)
            self.plant_saturated.append(1.0 if saturated else 0.0)

    def trim(self) -> int:
        """Cut to the intervals that have both their state and their step; returns how many."""
        n = min(self.n_states, self.n_steps)
        self.n_states = self.n_steps = n
        if self.keep:
            for name, width in (("t", 1), ("x", 13), ("f_act", 4), ("rho", 4), ("plant_saturated", 1)):
                del getattr(self, name)[n * width :]
        return n

    def save(self, path: str | Path, engine: SimEngine, extra: dict) -> None:
        meta = {
            "collisions": [{"t": c.t, "obstacle": c.obstacle, "position": list(c.position)}
                           for c in engine.world.collisions],
            "impacts": [list(i) for i in engine.impacts],
            **extra,
        }  # fmt: skip

        def cols(a: array, width: int) -> np.ndarray:  # a view of the array's buffer: no second copy in memory
            return np.frombuffer(a, dtype=float).reshape(-1, width)

        np.savez(path, t=cols(self.t, 1)[:, 0], x=cols(self.x, 13), f_act=cols(self.f_act, 4), rho=cols(self.rho, 4),
                 plant_saturated=cols(self.plant_saturated, 1)[:, 0], meta=json.dumps(meta))  # fmt: skip


class LockstepServer:
    def __init__(self, mission: Mission, port: int, host: str = "127.0.0.1", control_rate_hz: float | None = None,
                 peer_timeout_s: float = 10.0, step_timeout_s: float = 5.0, log=None,
                 gcs: tuple[str, int] | None = None, tcp: bool = False,
                 speed: float | None = None, allow: list[tuple[int, int]] | None = None,
                 signing_key: bytes | None = None, playout: bool = False,
                 free_run: bool = False, control: tuple[str, int] | None = None) -> None:  # fmt: skip
        self.mission = mission
        self.engine = SimEngine.for_rate(mission, control_rate_hz or mission.controller.ftc_rate_hz)
        self.link = TcpServerEndpoint(1, 1, bind=(host, port)) if tcp else UdpEndpoint(1, 1, bind=(host, port))
        self.transport = "tcp" if tcp else "udp"
        if not tcp:
            self.link.spin_s = 0.002  # see UdpEndpoint.spin_s
        self.link.fast_ids = frozenset({px4_api.mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS})
        # a flight stack introduces itself with a HEARTBEAT (PX4 SITL and the companion do);
        # anything else sent first, by anyone, does not make its sender the peer
        if not tcp:
            self.link.peer_types = {"HEARTBEAT"}
        self.peer_timeout_s = peer_timeout_s
        self.step_timeout_s = step_timeout_s
        self.truth = TruthLog()
        # the raw sensors an autopilot's estimator reads (a flight stack on TCP: PX4): seeded noise, bias,
        # quantisation (mission [sensors]); the companion's direct mode on UDP reads none of them
        self.hil = HilSensors.for_mission(mission, self.engine.interval_us * 1e-6) if tcp else None
        self.log = log or (lambda s: None)
        self._v_prev = (0.0, 0.0, 0.0)
        # with a flight stack on TCP (a real PX4) the face must not pose as the vehicle: see vehicle_face
        self.face = VehicleFace(gcs, autopilot_attached=tcp) if gcs else None
        self.armed = False
        self.speed = speed  # None: lockstep; else real time × speed, last commands kept
        if playout and speed is None:
            raise ValueError("playout needs real-time mode (a speed)")
        self.playout = PlayoutBuffer() if playout else None
        if playout and not tcp:
            self.link.spin_s = 0.0  # commands come well ahead of their time: no need to poll
        self.control: ControlPort | None = None
        if control is not None:  # the mission's epoch, and a client outside the lockstep to pace to (control.py)
            self.control = ControlPort(control, self.engine.set_epoch, self.log)
            self.engine.set_epoch(math.inf)  # no fault, no disturbance before the mission has begun
        # PX4 SITL answers nothing until its clock has advanced: free-run until it does
        self.free_run = free_run
        self.free_run_s = 60.0  # PX4 boots in a few wall seconds; give up after this long
        self.free_run_intervals = 0
        # lockstep's ceiling: a client outside the lockstep (a companion flying PX4 in OFFBOARD) must keep up
        self.max_speed: float | None = None
        self.ended: str | None = None  # why the run ended early, if a peer left
        self.deadline_misses = 0
        self.miss_times: list[float] = []
        self.caught_up = 0  # real time: intervals entered behind the wall clock, answered in lockstep
        self._last_controls = None
        self._last_usec = -1
        self._batch: list = []  # the last batch sent, as (codec, message arguments)
        self.resends = 0
        self.lagged_answers = 0  # actuator messages stamped before the last batch (PX4: ignored, see below)
        # PX4 stamps each HIL_ACTUATOR_CONTROLS with the HIL_SENSOR time it answers (0 of 17,000 otherwise
        # in a lockstep mission): in lockstep with PX4 only the answer to the last batch steps the plant,
        # so one late answer (seen at the end of the free run under load) cannot shift every later step
        # by an interval. The companion's direct mode stamps its own slots: it keeps the looser rule.
        self.exact_answers = tcp and speed is None
        if allow is not None:
            self.link.allowed = set(allow)
        if signing_key is not None:
            self.link.setup_signing(signing_key)
        self._lockstep_batch = px4_api.lockstep_batch
        self._decode_commands = decode_commands
        self.prof: loopprof.LoopProfile | None = None

    def _profile(self, prof: loopprof.LoopProfile) -> None:
        """APF_LOOP_PROFILE: time the loop's parts (mavio.loopprof)."""
        self.prof = prof
        if isinstance(self.link, UdpEndpoint) and not isinstance(self.link, TcpServerEndpoint):
            prof.endpoint(self.link)
        else:
            self.link._ingest = prof.wrap("decode", self.link._ingest)
            self.link._frames_args = prof.wrap("encode", self.link._frames_args)
        self.engine = loopprof.TimedProxy(self.engine, prof, step="physics", truth="state", measured="state")
        self._lockstep_batch = prof.wrap("encode", self._lockstep_batch)
        self._decode_commands = prof.wrap("decode", self._decode_commands)
        self._usable = prof.wrap("decode", self._usable)
        self.truth = loopprof.TimedProxy(self.truth, prof, state="truth", step="truth")
        if self.control is not None:
            self.control = loopprof.TimedProxy(self.control, prof, poll="control port", hold="control port")
        if self.face is not None:
            self.face = loopprof.TimedProxy(self.face, prof, tick="gcs")

    def _send_batch(self) -> None:
        eng = self.engine
        ms = eng.mission
        tr = eng.truth()
        us = eng.time_usec
        acc = px4_api.acceleration(tr.v, self._v_prev, eng.interval_us * 1e-6) if eng.k else (0.0, 0.0, 0.0)
        self._v_prev = tr.v
        # packed straight from the message arguments (no pymavlink objects: the same bytes)
        batch = self._lockstep_batch(us, tr, eng.measured(tr), acc, ms.vehicle.g, us % GPS_PERIOD_US == 0,
                                       self.hil)  # fmt: skip
        self.link.send_args(*batch)
        self._batch = batch
        if self.face is not None:
            self.face.tick(us, tr, ms.faults.rho(tr.t), self.armed)
        self.truth.state(tr.t, tr.p + tr.v + tr.q + tr.omega)

    def _checked(self, msg) -> bool:
        """An actuator message with finite controls in range (anything else is counted)."""
        if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
            return False
        try:
            c0, c1, c2, c3 = msg.controls[:4]
            ok = -0.01 <= c0 <= 1.01 and -0.01 <= c1 <= 1.01 and -0.01 <= c2 <= 1.01 and -0.01 <= c3 <= 1.01
        except (TypeError, AttributeError, ValueError):
            ok = False
        if not ok:
            self.link.stats.reject("actuator controls not finite or outside [0, 1]")
        return ok

    def _offer(self, msg) -> bool:
        """Playout: a checked command into the buffer; True if it was kept."""
        if not self._checked(msg):
            return False
        why = self.playout.offer(msg, self.engine.time_usec)
        if why == "stale":
            self.link.stats.rx_stale += 1
        elif why == "ahead":
            self.link.stats.reject("actuator time too far ahead of the simulator")
        return why is None

    def _usable(self, msg) -> bool:
        """An actuator message that may drive the motors: finite controls in range, not
        older than the last one used. Anything else is counted and ignored."""
        if not self._checked(msg):
            return False
        stats = self.link.stats
        if msg.time_usec < self._last_usec:
            stats.rx_stale += 1
            return False
        if msg.time_usec > self.engine.time_usec:  # from the future: not an answer to anything sent
            stats.reject("actuator time ahead of the simulator")
            return False
        self._last_usec = msg.time_usec
        if msg.time_usec != self.engine.time_usec:  # an answer to an earlier batch (see the summary)
            self.lagged_answers += 1
        return True

    def _await_controls(self):
        """Lockstep: wait for the answer to the last batch. A batch (or its answer) lost on
        the way is sent again every RESEND_S; a flight stack answers a repeat it has already
        answered by repeating its command."""
        now = time.monotonic()
        deadline = now + self.step_timeout_s
        resend = now + RESEND_S
        while True:
            now = time.monotonic()
            left = deadline - now
            if left <= 0:
                raise PeerTimeout(
                    f"no HIL_ACTUATOR_CONTROLS for {self.step_timeout_s:g} s at t = {self.engine.t:.3f} s"
                )
            if now >= resend and self._batch:
                self.link.send_args(*self._batch)
                self.resends += 1
                resend = now + RESEND_S
            got = None
            for msg in self.link.recv(min(left, max(resend - now, 0.001))):
                if self.playout is not None:
                    if self._offer(msg):
                        got = True  # the rest of the datagram may hold more of the schedule
                elif self.exact_answers and self._checked(msg) and msg.time_usec < self.engine.time_usec:
                    self.link.stats.rx_stale += 1  # PX4 answering an earlier batch: not this one's answer
                    self.lagged_answers += 1
                elif self._usable(msg):
                    return msg
            if got:
                return self.playout.due(self.engine.time_usec)

    def _controls_by_deadline(self, t0: float, k: int):
        """Real-time mode: collect actuator messages until this interval's wall-clock end;
        a batch not answered by then is a missed deadline and the last commands are kept.
        Entered behind the wall clock (this process was held up: on 2 cores PX4's real-time
        threads preempt it), it waits for this batch's answer instead, up to one interval, and
        catches up answer by answer. Stepping on without waiting sent PX4 bursts of batches
        that it took in one read and its EKF integrated as one long IMU step: its velocity
        estimate went off by up to 1 m/s, its height by up to 3 m (the paper mission, ×1)."""
        period = self.engine.interval_us * 1e-6 / self.speed
        due = t0 + (k + 1) * period
        answer_usec = self.engine.time_usec  # the time of the batch just sent
        behind = due <= time.perf_counter()
        if behind:
            self.caught_up += 1
            due = time.perf_counter() + period
        fresh = False
        while not (fresh and behind):
            left = due - time.perf_counter()
            if left <= 0:
                break
            for msg in self.link.recv(left):
                if self._usable(msg):
                    self._last_controls = msg
                    fresh = fresh or msg.time_usec == answer_usec
        if not fresh:
            self.deadline_misses += 1
            self.miss_times.append(self.engine.t)
        return self._last_controls

    def _playout_by_deadline(self, t0: float, k: int):
        """Real time with playout: buffer what arrives until this interval's wall-clock end,
        then apply the newest command due by the interval's start; an interval with no
        command stamped for it is a missed deadline (the one in force is kept)."""
        due = t0 + (k + 1) * self.engine.interval_us * 1e-6 / self.speed
        late = 0
        while True:
            left = due - time.perf_counter()
            # behind the wall clock (this process was held up): still take what has come,
            # without waiting (a bounded number), or the intervals caught up on would all
            # miss their commands
            if left <= 0:
                late += 1
            msgs = self.link.recv(left if left > 0 else 0.0)
            if left <= 0 and (not msgs or late > 64):
                break
            for msg in msgs:
                self._offer(msg)
        now = self.engine.time_usec
        msg = self.playout.due(now)
        if msg is None or self.playout.current_usec != now:
            self.deadline_misses += 1
            self.miss_times.append(self.engine.t)
        return msg

    def run(self, truth_log: str | Path | None = None) -> dict:
        """Serve one mission in lockstep; returns a summary."""
        ms, eng = self.mission, self.engine
        self.truth.keep = truth_log is not None
        self.log(f"sim-bridge: lockstep on {self.transport} {self.link.port}, waiting for the flight stack")
        deadline = time.monotonic() + self.peer_timeout_s
        while self.link.peer is None:
            left = deadline - time.monotonic()
            if left <= 0:
                port = self.link.port
                self._close()
                raise PeerTimeout(f"no peer within {self.peer_timeout_s:g} s on {self.transport} port {port}")
            if self.face is not None:
                self.face.idle()  # a ground station sees the vehicle while it waits
            first = self.link.recv(min(left, 1.0))
            if first and self.link.allowed is None:  # commands only from whoever introduced itself
                self.link.allowed = {(first[0].get_srcSystem(), first[0].get_srcComponent())}
            if first and self.face is not None and self.transport == "tcp":
                self.face.attach(first[0].get_srcSystem())  # the autopilot's system id (PX4: instance + 1)
        self.link.peer_types = None
        prof = loopprof.for_process("sim-bridge")
        if prof is not None:
            self._profile(prof)
            prof.start()
        n_ticks = int(round(ms.duration_s * 1e6 / eng.interval_us)) + 1
        px4_api.reset_saturation_counts()
        self._t0 = time.perf_counter()
        completed = False
        try:
            first = self._free_run(n_ticks) if self.free_run else None
            if first is None:
                self._send_batch()
            self._loop(n_ticks, first)
            completed = True
            if self.speed is not None:
                # nothing answers the last batch, so nothing would notice it lost: repeat it
                for _ in range(FINAL_REPEATS):
                    time.sleep(FINAL_REPEAT_S)
                    self.link.send_args(*self._batch)
        except KeyboardInterrupt:
            pass  # stopped by a signal: the truth so far is still written
        except ConnectionError as e:  # a TCP flight stack went away (PX4 stopped): the truth so far is written
            self.log(f"sim-bridge: {e} at t = {eng.t:.3f} s")
            self.ended = str(e)
        wall = time.perf_counter() - self._t0
        if prof is not None:
            prof.stop(eng.k)
            prof.write()
        n = self.truth.trim()
        epoch = eng.epoch_s if math.isfinite(eng.epoch_s) else None
        summary = {"sim_time_s": eng.t, "wall_time_s": wall, "link": self.link.stats.as_dict(),
                   "mode": "lockstep" if self.speed is None else f"real time ×{self.speed:g}",
                   "deadline_misses": self.deadline_misses, "intervals": max(n - 1, 0),
                   "caught_up_intervals": self.caught_up,
                   "deadline_miss_times_s": self.miss_times[:100], "completed": completed,
                   "batches_resent": self.resends, "lagged_answers": self.lagged_answers, "mission_epoch_s": epoch,
                   "free_run_intervals": self.free_run_intervals, "ended": self.ended,
                   "saturated": px4_api.saturation_counts(),
                   "client_gate": self.control.stats.as_dict() if self.control is not None else None}  # fmt: skip
        if self.playout is not None:
            summary["playout"] = self.playout.stats.as_dict()
        if truth_log is not None:
            self.truth.save(truth_log, eng, summary)
        self._close()
        return summary

    def _poll_control(self) -> None:
        """The control port (sim_bridge.control): the mission's t = 0 from whoever flies it,
        and the clock of a client to pace the lockstep to."""
        self.control.poll()

    def _free_run(self, n_ticks: int):
        """PX4's start-up: it answers nothing until its clock (driven by our HIL_SENSOR
        stamps) has advanced, so the first intervals run unanswered, motors off, paced at
        the wall clock × speed (like the simulators PX4 ships with), until its first
        HIL_ACTUATOR_CONTROLS. Returns that message (None if the mission ended first);
        the interval it answers is then stepped with it, in lockstep from there on."""
        eng = self.engine
        pace = self.speed or 1.0
        t0 = time.perf_counter()
        deadline = time.monotonic() + self.step_timeout_s + self.free_run_s
        while eng.k < n_ticks - 1:
            self._send_batch()
            due = t0 + eng.k * eng.interval_us * 1e-6 / pace
            while True:
                for msg in self.link.recv(max(due - time.perf_counter(), 0.0)):
                    if self._usable(msg):  # the intervals PX4 left unanswered: up to the batch it answers
                        self.free_run_intervals = msg.time_usec // eng.interval_us
                        return msg
                if time.perf_counter() >= due:
                    break
            if time.monotonic() > deadline:
                raise PeerTimeout(f"no HIL_ACTUATOR_CONTROLS within {self.free_run_s + self.step_timeout_s:g} s "
                                  f"of free-running (t = {eng.t:.3f} s)")  # fmt: skip
            row = eng.step([0.0] * 4)
            self.truth.step(row.f, row.rho, row.plant_saturated)
            if self.control is not None and eng.k % CONTROL_POLL_INTERVALS == 0:
                self._poll_control()
        return None

    def _loop(self, n_ticks: int, first=None) -> None:
        eng = self.engine
        ms = eng.mission
        for k in range(eng.k, n_ticks):
            if k % CONTROL_POLL_INTERVALS == 0 and self.control is not None:
                self._poll_control()
                ms = eng.mission
            if k == n_ticks - 1:
                self.truth.step(eng.state.f, ms.faults.rho(eng.t), False)
                break
            if first is not None:
                msg, first = first, None
                self._t0 = time.perf_counter() - (k + 1) * eng.interval_us * 1e-6 / (self.speed or 1.0)
            elif self.speed is None or k == 0:  # real time starts once the flight stack has answered once
                if self.max_speed is not None:  # lockstep, but no faster than max_speed × wall clock
                    ahead = self._t0 + eng.t / self.max_speed - time.perf_counter()
                    if ahead > 0.0:
                        time.sleep(ahead)
                if self.control is not None and self.speed is None:  # … nor ahead of a paced client
                    self.control.hold(eng.t)
                msg = self._await_controls()
                if k == 0:
                    self._t0 = time.perf_counter() - eng.interval_us * 1e-6 / (self.speed or 1.0)
            elif self.playout is not None:
                msg = self._playout_by_deadline(self._t0, k)
            else:
                msg = self._controls_by_deadline(self._t0, k)
            if msg is None:  # real time, nothing yet: hold the motors off
                armed, thrusts = False, [0.0] * 4
            else:
                armed = self.armed = bool(msg.mode & MODE_ARMED)
                thrusts = self._decode_commands(list(msg.controls[:4]), ms.vehicle) if armed else [0.0] * 4
            row = eng.step(thrusts)
            self._send_batch()  # the flight stack waits on this: bookkeeping comes after
            self.truth.step(row.f, row.rho, row.plant_saturated)

    def _close(self) -> None:
        self.link.close()
        if self.control is not None:
            self.control.close()
        if self.face is not None:
            self.face.close()
