"""Everything that defines and runs a swarm: the PFSM model, missions, the engine, traces.

`sim.fsm` and `sim.trace` are pure numpy; the pymunk engine is imported only when used.
"""

from __future__ import annotations

from sim.errors import FSMError, MissionError, PfsmError, TraceError
from sim.fsm import FSM, Behaviour, Condition, Ground, State, Transition, Variant, emit_fsm, parse_fsm
from sim.trace import Trace, TraceSet

__all__ = [
    "FSM", "Behaviour", "Condition", "Ground", "State", "Transition", "Variant", "emit_fsm", "parse_fsm",
    "Trace", "TraceSet", "PfsmError", "FSMError", "TraceError", "MissionError",
]
