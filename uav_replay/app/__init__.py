"""One run of the tool end to end: the orchestration above ``replay``, ``viz`` and ``sim``.

``runner`` drives one recording's bundles through the ``pipeline`` stages; ``session`` runs a whole
review (source -> check -> clock -> runner -> Rerun sink -> report); ``report`` writes its JSON,
Markdown and plots; ``frame_dump`` one frame's intermediates; ``batch`` many runs on Ray;
``labels`` and ``weights`` feed and load the RGB detector; ``offsets`` drives the detectors to time
the sensors against VICON (``check --motion``); ``simulate`` writes a simulated recording to disk;
``config`` merges a TOML file into the parameter dataclasses. Nothing below this package imports it.
"""
