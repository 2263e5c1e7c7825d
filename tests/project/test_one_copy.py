"""One copy of each equation and rule (issue 15): the wrench balance, the fault monitor's
rule, the event bookkeeping and the clearance geometry, each stated once and giving the
same bits on floats (compiled) and over arrays (the batch runner, passive estimation)."""

from __future__ import annotations

import numpy as np

from companion.estimation import wrench_model as W
from companion.estimation.fault_monitor import EventBook, FaultMonitor, motor_condition
from companion.mission.metrics import axis_clearance, inside_cylinder, min_clearance_per_obstacle, surface_clearance
from quadmodel import arraymode
from quadmodel.vehicle import VehicleParams
from quadmodel.world import Obstacle


def test_wrench_balance_is_the_written_out_formula_bit_for_bit_on_floats_and_arrays():
    P = VehicleParams()
    rng = np.random.default_rng(3)
    A = arraymode.modules().wrench_model
    a, v, w, wd = (rng.normal(size=(3, 50)) for _ in range(4))
    q = rng.normal(size=(4, 50))
    q /= np.linalg.norm(q, axis=0)
    m, g, K, (Jx, Jy, Jz) = P.m, P.g, P.K, P.J
    for k in range(50):
        qw, qx, qy, qz = q[:, k].tolist()
        e = (2.0 * (qx * qz + qw * qy), 2.0 * (qy * qz - qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy))
        assert W.thrust_axis((qw, qx, qy, qz)) == e
        ak, vk, wk, dk = (tuple(x[:, k].tolist()) for x in (a, v, w, wd))
        u = ((m * ak[0] + K[0] * vk[0]) * e[0] + (m * ak[1] + K[1] * vk[1]) * e[1]
             + (m * (ak[2] + g) + K[2] * vk[2]) * e[2])  # fmt: skip
        assert W.collective(m, g, K, ak, vk, e) == u
        p_, q_, r_ = wk
        tau = (Jx * dk[0] + (Jz - Jy) * q_ * r_, Jy * dk[1] + (Jx - Jz) * p_ * r_, Jz * dk[2] + (Jy - Jx) * p_ * q_)
        assert W.torque(P.J, dk, wk) == tau
        assert W.gyroscopic(P.J, wk, 0.002)[0] == 0.002 * (Jz - Jy) * q_ * r_  # the predictor's trapezoid term
    e3 = A.thrust_axis(tuple(q))
    u_arr = A.collective(m, g, K, tuple(a), tuple(v), e3)
    tau_arr = A.torque(P.J, tuple(wd), tuple(w))
    for k in range(50):
        ek = tuple(float(x[k]) for x in e3)
        assert ek == W.thrust_axis(tuple(q[:, k].tolist()))
        assert u_arr[k] == W.collective(m, g, K, tuple(a[:, k].tolist()), tuple(v[:, k].tolist()), ek)
        assert tuple(float(x[k]) for x in tau_arr) == W.torque(P.J, tuple(wd[:, k].tolist()), tuple(w[:, k].tolist()))


def test_the_fault_rule_over_arrays_is_the_monitors():
    rng = np.random.default_rng(5)
    faulty = rng.random((4, 200)) < 0.5
    rho = rng.random((4, 200))
    sd = 0.2 * rng.random((4, 200))
    cond = arraymode.modules().fault_monitor.motor_condition(faulty, rho, sd, 0.85, 0.05)
    for i, k in np.ndindex(4, 200):
        f, r, s = bool(faulty[i, k]), float(rho[i, k]), float(sd[i, k])
        assert bool(cond[i, k]) == motor_condition(f, r, s, 0.85, 0.05)
        assert motor_condition(f, r, s, 0.85, 0.05) == (r > 0.9 if f else (r < 0.85 and r + 2.0 * s < 1.0))


def test_event_book_books_trap_changes_and_fault_reports():
    b = EventBook(monitor=FaultMonitor(hold_s=0.1))
    assert b.trap(0.0, False) is None
    assert b.trap(1.0, True) == "trap detected"
    assert b.trap(1.1, True) is None
    assert b.trap(2.0, False) == "trap left"
    healthy, weak, sd = [1.0] * 4, [1.0, 1.0, 0.5, 1.0], [0.01] * 4
    assert b.faults(2.0, healthy, sd) == []
    assert b.faults(3.0, weak, sd) == [] and b.monitor.pending(2)
    kinds = b.faults(3.1, weak, sd)
    assert [(k, i) for k, i, _ in kinds] == [("fault", 2)] and not b.monitor.pending(2)
    assert [e for _, e in b.events] == ["trap detected", "trap left", "motor 3 effectiveness 0.50 +/- 0.01"]


def test_clearance_geometry():
    ob = Obstacle(0.0, 0.0, 2.0, 1.5, 1.0)  # x, y, z_o, r_p, r_c
    p = np.array([[3.0, 4.0, 1.0], [0.5, 0.0, 1.0], [0.5, 0.0, 2.5]])
    assert axis_clearance(p, ob).tolist() == [5.0, 0.5, np.inf]
    assert surface_clearance(p, ob).tolist() == [4.0, -0.5, np.inf]
    assert inside_cylinder(p, ob).tolist() == [False, True, False]
    assert min_clearance_per_obstacle(p, [ob, Obstacle(0.0, 0.0, 0.5, 1.5, 1.0)]) == [0.5, None]
