"""The run's safety outcome (refused, stopped, completed): :mod:`qpdual.control.outcome`.

The records moved below the simulator so that the scene-free phase sequencer
(:mod:`qpdual.control.phases`) can raise and record them; this module keeps the old
import path.
"""

from qpdual.control.outcome import REFUSAL_REASONS, STOP_REASONS, RunRefused, SafeStop

__all__ = ["REFUSAL_REASONS", "STOP_REASONS", "RunRefused", "SafeStop"]
