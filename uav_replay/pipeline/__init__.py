"""Pure perception stages: numpy arrays and small dataclasses in, dataclasses out.

Nothing here opens a file, logs to Rerun, reads the clock or imports torch at module level.
"""
