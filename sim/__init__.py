"""The simulated conference hall: a differential-drive robot among social-force pedestrians.

Pure computation: no I/O beyond reading the packaged layout and scenario files, no globals.
`World.reset(layout, scenario, seed)` and `World.step(command)` return immutable `WorldState`
snapshots at a fixed dt of 1/60 s.
"""

from sim.layout import Layout, load_layout
from sim.state import Command, Contact, RobotState, WorldState

__all__ = ["Command", "Contact", "Layout", "RobotState", "WorldState", "load_layout"]
