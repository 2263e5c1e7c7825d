"""companion: improved-APF obstacle avoidance and adaptive fault-tolerant control for quadrotors."""

__version__ = "0.1.0"

import quadmodel  # noqa: E402,F401  (decides compiled or interpreted math: quadmodel/fastpath.py)
