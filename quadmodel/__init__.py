"""The shared model both programs stand on: units and frames, the vehicle, its state, the world,
faults, the plant physics, the parameters and the mission as plain data. No MAVLink, no sockets.

Importing it decides, once per process, whether the compiled math modules or their sources
run (quadmodel/fastpath.py)."""

from quadmodel import fastpath as _fastpath

_fastpath.activate()
