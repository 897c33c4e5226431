"""One exception root for the whole tool, one subclass per package.

Each class carries the process exit code the CLI uses for it, so a failure always ends with a
one-line message and a documented code (README, "Exit codes"). Caller misuse inside the library
(wrong types, impossible argument combinations) stays ``ValueError`` / ``TypeError``.
"""

from __future__ import annotations


class UavReplayError(Exception):
    """Root of every error the tool reports to a user. ``exit_code`` is what the CLI exits with."""

    exit_code: int = 1


class UsageError(UavReplayError):
    """Bad arguments or configuration: unknown scenario, negative duration, bad TOML key."""

    exit_code = 2


class SchemaError(UavReplayError):
    """A message or schema that does not match the recording contract."""

    exit_code = 2


class ReplayError(UavReplayError):
    """A recording that cannot be read at all (missing, not MCAP, nothing recoverable)."""

    exit_code = 2


class OutputExistsError(UavReplayError):
    """The output path exists and ``--force`` was not given; nothing was written."""

    exit_code = 4


class OutputWriteError(UavReplayError):
    """An output could not be written: its file system is full, its folder was removed or refuses
    the write, the file size limit was reached, or the Rerun file sink stopped writing. The message
    names the path, the cause and what was left on disk; nothing incomplete is under the final name."""

    exit_code = 7


class OutputBusyError(UavReplayError):
    """Another process is writing the same output (it holds the lock on ``OUT.partial``); this
    process wrote nothing."""

    exit_code = 8


class MissingStreamError(UavReplayError):
    """The recording lacks a stream the command cannot do without (e.g. no camera for ``run``)."""

    exit_code = 5


class SimError(UavReplayError):
    """The simulator was asked for something it cannot produce (bad trajectory file, scene)."""

    exit_code = 2


class PipelineError(UavReplayError):
    """A perception stage cannot run (missing or incompatible detector weights)."""

    exit_code = 6


EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_RECOVER_LOSSY = 3
EXIT_INTERRUPTED = 130
