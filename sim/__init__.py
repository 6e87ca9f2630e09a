"""Everything that defines and runs a swarm: the PFSM model, missions, the engine, traces.

`sim.fsm` and `sim.trace` are pure numpy; the pymunk engine (`simulate`, `run_many`, ...) is
imported only when one of its names is first used, so `import sim.fsm` never loads pymunk.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sim.errors import FSMError, MissionError, PfsmError, TraceError
from sim.fsm import FSM, Behaviour, Condition, Ground, State, Transition, Variant, emit_fsm, parse_fsm
from sim.trace import Trace, TraceSet

if TYPE_CHECKING:
    from sim.engine import RunResult, simulate
    from sim.missions import get_mission
    from sim.runner import SimJob, derive_seeds, run_job, run_many

_LAZY = {
    "simulate": "sim.engine",
    "RunResult": "sim.engine",
    "SimJob": "sim.runner",
    "run_job": "sim.runner",
    "run_many": "sim.runner",
    "derive_seeds": "sim.runner",
    "get_mission": "sim.missions",
}

__all__ = [
    "FSM", "Behaviour", "Condition", "Ground", "State", "Transition", "Variant", "emit_fsm", "parse_fsm",
    "Trace", "TraceSet", "PfsmError", "FSMError", "TraceError", "MissionError",
    "simulate", "RunResult", "SimJob", "run_job", "run_many", "derive_seeds", "get_mission",
]


def __getattr__(name: str) -> Any:
    """Import the engine's names on first use (PEP 562)."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
