"""sim-bridge: a MAVLink-speaking software-in-the-loop quadrotor simulator with motor faults."""

__version__ = "0.1.0"

import quadmodel  # noqa: E402,F401  (decides compiled or interpreted math: quadmodel/fastpath.py)
