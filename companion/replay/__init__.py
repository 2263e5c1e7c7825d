"""Replay of recorded flights: the sessions and logs, the per-flight estimates, the text and
HTML reports."""
