"""uav-replay: replay synchronised MCAP recordings of a UAV sensor rig through a perception
pipeline and review every frame in Rerun.

Layers, top to bottom (enforced by tests/test_layers.py: imports point down, never sideways):
    cli/       argument parsing and exit codes only
    app/       one run end to end: runner, session, report, frame dump, batch, labels, weights,
               motion offsets, simulate-to-file, config
    viz/       everything Rerun                       } siblings: none imports
    replay/    files and time: MCAP source, writer,   } another
               clock, sync, player, check             }
    sim/       the simulated rig (pure: returns records, never writes files)
    pipeline/  perception stages (pure: numpy in, dataclasses out) and the per-frame result
    schemas/   message records, ROS 2 definitions, the topic contract, the synchronised bundle
    geometry, errors   pure frame / pinhole / quaternion maths; the error classes
"""

__version__ = "0.1.0"
