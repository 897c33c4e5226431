"""The simulated rig: scene, drone, sensor models, clock faults. Pure: it yields records and
planned log times; ``replay/simulate.py`` writes them to MCAP."""
