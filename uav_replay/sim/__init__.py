"""The simulated rig: scene, drone, sensor models, clock faults. Pure: it yields records and
planned log times; ``app/simulate.py`` writes them to MCAP.

``simulate_messages(scenario, seed=, duration_s=, trajectory=)`` is the entry point (see
:mod:`uav_replay.sim.rig_sim`); :class:`SimScene` renders single frames for any pose. They are
imported lazily so ``uav_replay.sim.scenario`` stays cheap to import.
"""

from __future__ import annotations

from typing import Any

__all__ = ["SimMessage", "SimRun", "SimScene", "simulate_messages"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from uav_replay.sim import rig_sim

        return getattr(rig_sim, name)
    raise AttributeError(f"module 'uav_replay.sim' has no attribute {name!r}")
