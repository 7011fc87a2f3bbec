"""Fixtures of tests/evaluation (defined in runlog_fixtures.py, importable by that unique name)."""

from runlog_fixtures import *  # noqa: F401,F403
