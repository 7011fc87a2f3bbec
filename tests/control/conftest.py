"""Fixtures of tests/control (defined in control_fixtures.py, importable by that unique name)."""

from control_fixtures import *  # noqa: F401,F403
