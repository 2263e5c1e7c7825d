"""companion: improved-APF obstacle avoidance and adaptive fault-tolerant control for quadrotors."""

__version__ = "0.1.0"

from companion import fastpath as _fastpath  # noqa: E402

_fastpath.activate()  # compiled math modules, or their sources when stale (companion/fastpath.py)
