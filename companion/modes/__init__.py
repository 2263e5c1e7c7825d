"""Flight modes: direct (the companion closes the attitude loop over MAVLink), offboard (an
autopilot flies the reference), the failsafe and the run record they write."""
