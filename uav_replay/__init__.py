"""uav-replay: replay synchronised MCAP recordings of a UAV sensor rig through a perception
pipeline and review every frame in Rerun.

Layers (enforced by tests/test_layers.py):
    schemas/   message records, ROS 2 definitions, the topic contract
    geometry   pure frame / pinhole / quaternion maths shared by sim/ and pipeline/
    sim/       the simulated rig (pure: returns records, never writes files)
    pipeline/  perception stages (pure: numpy in, dataclasses out)
    replay/    files and time: MCAP source, writer, clock, sync, player, check
    viz/       everything Rerun
    cli/       argument parsing and exit codes only
"""

__version__ = "0.1.0"
