"""The simulated conference hall: a differential-drive robot among social-force pedestrians.

Pure computation: no I/O beyond reading the packaged layout and scenario files, no globals.
`World.reset(layout, scenario, seed)` and `World.step(command)` return immutable `WorldState`
snapshots at a fixed dt of 1/60 s.
"""

from sim.layout import Layout, load_layout
from sim.state import Command, Contact, RobotState, WorldState

__all__ = ["Command", "Contact", "Layout", "RobotState", "World", "WorldState", "load_layout"]


def __getattr__(name: str) -> object:
    """`sim.World` is imported lazily (it pulls in pymunk and scipy)."""
    if name == "World":
        from sim.world import World

        return World
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
