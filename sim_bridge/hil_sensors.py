"""The raw sensors an autopilot's estimator reads (HIL_SENSOR, HIL_GPS), with seeded noise,
bias and quantisation (the mission's [sensors], quadmodel.mission.Sensors).

PX4 checks its sensors: a barometer or magnetometer whose value does not change over many
samples is "STALE" and fails pre-arm, and EKF2 expects the noise of real sensors. So the
PX4-facing messages carry what a Pixhawk-class IMU, magnetometer and barometer and a u-blox
GPS would give:

- accelerometer and gyro: true value + turn-on bias (seeded, per axis) random-walking at
  `*_bias_walk`·√dt + white noise of σ = density·√(sample rate); clipped at the full
  scale and quantised to its LSB (2·range / 2^imu_bits).
- magnetometer: the true field + a constant bias + white noise, quantised.
- barometer: the pressure of the true altitude + a slow Gauss–Markov drift + white
  noise (both in metres of pressure altitude), quantised in Pa; the pressure-altitude
  field is the ISA altitude of the pressure sent; the temperature is ISA's with noise.
- GPS: position + white noise + a slow Gauss–Markov drift (horizontal per axis and
  altitude), velocity + white noise, at the message's degE7 / mm / cm/s resolution;
  eph/epv and the satellite count vary with a slow "sky quality" process.

Who reads what: a companion flying sim-bridge directly (companion/modes/direct.py) skips
HIL_SENSOR and HIL_GPS unread and flies by LOCAL_POSITION_NED / ATTITUDE_QUATERNION /
HIL_STATE_QUATERNION, so these errors change nothing it computes; the in-process runner
never builds these messages. The draws come from their own numpy Generators, seeded from
the mission seed apart from quadmodel.sensors.NoisySensor's, so the estimator-noise
draws are the same with or without them, and one seed gives the same messages bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from quadmodel import frames
from quadmodel.mission import Mission, Sensors
from quadmodel.state import Vec3, VehicleState
from sim_bridge import px4_api

# the seed sequence's second word: this module's streams, apart from NoisySensor's
STREAM = 0x48494C53  # "HILS"
N_IMU = 18  # standard normal draws per HIL_SENSOR sample
N_GPS = 10  # per HIL_GPS message
QUALITY_TAU_S = 20.0  # correlation time of the GPS's sky quality (eph, epv, satellites)


def _quantise(x: float, lsb: float) -> float:
    """x to a whole number of LSBs (lsb 0: as is; not finite: as is, never an error)."""
    return round(x / lsb) * lsb if lsb > 0.0 and abs(x) < 1e300 else x


def _clip(x: float, r: float) -> float:
    return -r if x < -r else r if x > r else x


class _Normals:
    """Standard normal draws, `width` at a time, drawn from a Generator in blocks."""

    def __init__(self, rng: np.random.Generator, width: int, block: int) -> None:
        self.rng, self.width, self.block = rng, width, block
        self._buf: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._buf):
            self._buf = self.rng.standard_normal((self.block, self.width)).tolist()
            self._i = 0
        w = self._buf[self._i]
        self._i += 1
        return w


class HilSensors:
    """Seeded sensor errors for one run. `imu_dt`: the HIL_SENSOR period (the lockstep
    interval), s. Each hil_sensor_args / hil_gps_args call is one sample and draws noise."""

    def __init__(self, cfg: Sensors, seed: int, imu_dt: float, block: int = 1024) -> None:
        self.cfg = c = cfg
        self.dt = imu_dt
        s_bias, s_imu, s_gps = np.random.SeedSequence([seed, STREAM]).spawn(3)
        self._imu = _Normals(np.random.default_rng(s_imu), N_IMU, block)
        self._gps = _Normals(np.random.default_rng(s_gps), N_GPS, max(16, block // 16))
        b = np.random.default_rng(s_bias).standard_normal(9).tolist()
        self.accel_bias = [c.accel_bias_mps2 * x for x in b[0:3]]
        self.gyro_bias = [c.gyro_bias_radps * x for x in b[3:6]]
        self.mag_bias = (c.mag_bias_gauss * b[6], c.mag_bias_gauss * b[7], c.mag_bias_gauss * b[8])
        rate = 1.0 / imu_dt
        self.accel_sigma = c.accel_noise_density * math.sqrt(rate)
        self.gyro_sigma = c.gyro_noise_density * math.sqrt(rate)
        self.accel_walk = c.accel_bias_walk * math.sqrt(imu_dt)
        self.gyro_walk = c.gyro_bias_walk * math.sqrt(imu_dt)
        self.accel_range = c.accel_range_g * frames.G0
        self.gyro_range = math.radians(c.gyro_range_dps)
        self.accel_lsb = 2.0 * self.accel_range / 2.0**c.imu_bits
        self.gyro_lsb = 2.0 * self.gyro_range / 2.0**c.imu_bits
        a = math.exp(-imu_dt / c.baro_drift_tau_s)
        self._baro_a, self._baro_b = a, c.baro_drift_m * math.sqrt(1.0 - a * a)
        self.baro_drift: float | None = None  # m; drawn stationary at the first sample
        self.gps_drift: list[float] | None = None  # m, ENU
        self.quality = 0.0  # the sky quality, a unit Gauss–Markov process
        self._gps_us = -1
        # what the GPS reports as its accuracy (1σ): the sum of its white and drift errors
        self.eph_m = math.sqrt(2.0) * math.hypot(c.gps_noise_m, c.gps_drift_m)
        self.epv_m = math.hypot(c.gps_alt_noise_m, c.gps_alt_drift_m)

    @staticmethod
    def for_mission(ms: Mission, imu_dt: float) -> HilSensors | None:
        """The mission's sensors at this HIL_SENSOR period; None when [sensors] is off."""
        return HilSensors(ms.sensors, ms.seed, imu_dt) if ms.sensors.enabled else None

    def imu(self, f_frd: Vec3, w_frd: Vec3, mag_frd: Vec3) -> tuple[list[float], list[float], list[float], list[float]]:
        """One IMU sample: (specific force, rates, field) measured, and the 5 draws left for
        the barometer and thermometer."""
        n = self._imu.next()
        ab, gb = self.accel_bias, self.gyro_bias
        sa, sg, wa, wg = self.accel_sigma, self.gyro_sigma, self.accel_walk, self.gyro_walk
        ra, rg, la, lg = self.accel_range, self.gyro_range, self.accel_lsb, self.gyro_lsb
        sm, lm, mb = self.cfg.mag_noise_gauss, self.cfg.mag_resolution_gauss, self.mag_bias
        f, w, m = [], [], []
        for i in range(3):
            ab[i] += wa * n[3 + i]
            gb[i] += wg * n[9 + i]
            f.append(_quantise(_clip(f_frd[i] + ab[i] + sa * n[i], ra), la))
            w.append(_quantise(_clip(w_frd[i] + gb[i] + sg * n[6 + i], rg), lg))
            m.append(_quantise(mag_frd[i] + mb[i] + sm * n[12 + i], lm))
        return f, w, m, n[15:18]

    def baro(self, alt_amsl_m: float, n: list[float]) -> tuple[float, float, float]:
        """(pressure hPa, pressure altitude m, temperature °C) at a true altitude."""
        c = self.cfg
        if self.baro_drift is None:
            self.baro_drift = c.baro_drift_m * n[1]
        else:
            self.baro_drift = self._baro_a * self.baro_drift + self._baro_b * n[1]
        p = _quantise(px4_api.pressure_pa(alt_amsl_m + self.baro_drift + c.baro_noise_m * n[0]), c.baro_resolution_pa)
        t_isa = 15.0 - 0.0065 * alt_amsl_m
        t = _quantise((t_isa if t_isa > -56.5 else -56.5) + c.baro_temp_noise_c * n[2], c.baro_temp_resolution_c)
        return frames.pa_to_hpa(p), px4_api.pressure_altitude_m(p), t

    def hil_sensor_args(self, time_usec: int, tr: VehicleState, acc_world_enu, g: float) -> tuple:
        """HIL_SENSOR's arguments for the truth tr (acc_world_enu: its acceleration over the
        last interval, as px4_api.acceleration gives it)."""
        f, w, m = px4_api.imu_truth(tr.q, tr.omega, acc_world_enu, g)
        fm, wm, mm, rest = self.imu(f, w, m)
        p_hpa, alt, temp = self.baro(px4_api.HOME_ALT_M + tr.p[2], rest)
        return px4_api.hil_sensor_fields(time_usec, fm, wm, mm, p_hpa, alt, temp)

    def hil_gps_args(self, time_usec: int, tr: VehicleState) -> tuple:
        """HIL_GPS's arguments for the truth tr; the drifts advance by the time since the
        last fix."""
        c = self.cfg
        n = self._gps.next()
        sig = (c.gps_drift_m, c.gps_drift_m, c.gps_alt_drift_m)
        if self.gps_drift is None or self._gps_us < 0:
            self.gps_drift = [sig[i] * n[3 + i] for i in range(3)]
            self.quality = n[9]
        else:
            dt = max(time_usec - self._gps_us, 0) * 1e-6
            a = math.exp(-dt / c.gps_drift_tau_s)
            b = math.sqrt(1.0 - a * a)
            self.gps_drift = [a * self.gps_drift[i] + sig[i] * b * n[3 + i] for i in range(3)]
            aq = math.exp(-dt / QUALITY_TAU_S)
            self.quality = aq * self.quality + math.sqrt(1.0 - aq * aq) * n[9]
        self._gps_us = time_usec
        d = self.gps_drift
        white = (c.gps_noise_m, c.gps_noise_m, c.gps_alt_noise_m)
        p = (tr.p[0] + d[0] + white[0] * n[0], tr.p[1] + d[1] + white[1] * n[1], tr.p[2] + d[2] + white[2] * n[2])
        vn, ve, vd = frames.enu_to_ned(tr.v)
        v = (vn + c.gps_vel_noise_mps * n[6], ve + c.gps_vel_noise_mps * n[7], vd + c.gps_vz_noise_mps * n[8])
        q = self.quality
        scale = 1.0 + 0.15 * q  # a worse sky: fewer satellites, larger reported errors
        sats = int(round(c.gps_satellites - 1.5 * q))
        sats = 4 if sats < 4 else sats
        return px4_api.hil_gps_fields(time_usec, p, v, self.eph_m * scale, self.epv_m * scale, sats)
