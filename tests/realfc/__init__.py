"""Helpers for tests against the real ArduCopter SITL binary (see sitl.py)."""
