"""MAVLink and process plumbing, shared by both programs: the codec, the wire conventions,
telemetry → state, the links, the tlog, signals and the loop profiler."""

import quadmodel  # noqa: E402,F401  (decides compiled or interpreted math: quadmodel/fastpath.py)
