"""Write recordings that follow the contract: ROS 2 CDR (profile ``ros2``), zstd chunks.

The writer always writes to ``<path>.partial`` (locked: a second writer of the same path gets
:class:`~uav_replay.errors.OutputBusyError`) and renames on :meth:`RecordingWriter.close`, so an
interrupted run never leaves a half file under the final name (:meth:`abort` removes it). A write
that fails (full disk, file size limit, the folder removed: :class:`uav_replay.outputs.GuardedFile`)
raises :class:`~uav_replay.errors.OutputWriteError` naming the path and the cause.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer

from uav_replay.errors import OutputExistsError
from uav_replay.outputs import PartialLock, partial_path

__all__ = ["RecordingWriter", "partial_path"]  # partial_path: callers name the .partial
from uav_replay.schemas import ros2
from uav_replay.schemas.contract import DEFAULT_CONTRACT, Contract, Role
from uav_replay.schemas.records import Record


class RecordingWriter:
    """Write records by role onto the contract's topics.

    :param path: final output path; written as ``<path>.partial`` until :meth:`close`.
    :param force: overwrite an existing ``path``; otherwise :class:`OutputExistsError`.
    :param chunk_size: bytes per zstd chunk (a truncated file loses at most the chunk being written).
    """

    def __init__(self, path: str | os.PathLike, *, contract: Contract = DEFAULT_CONTRACT, force: bool = False,
                 chunk_size: int = 4 * 1024 * 1024) -> None:
        self.path = Path(path)
        if self.path.exists() and not force:
            raise OutputExistsError(f"{self.path} exists; pass --force to overwrite it")
        self.contract = contract
        self._lock = PartialLock(self.path)
        self._tmp = self._lock.partial
        self._file = self._lock.open()
        self._writer = Ros2Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._schemas: dict[str, Any] = {}
        self._sequence: dict[str, int] = {}
        self.count = 0

    def _schema(self, ros_type: str) -> Any:
        if ros_type not in self._schemas:
            name = ros2.schema_name(ros_type)
            self._schemas[ros_type] = self._writer.register_msgdef(name, ros2.schema_text(name))
        return self._schemas[ros_type]

    def write(self, role: Role, record: Record, *, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Write one record on ``role``'s topic; ``log_time_ns`` is the host receive time."""
        spec = self.contract.spec(role)
        seq = self._sequence.get(spec.topic, 0)
        self._sequence[spec.topic] = seq + 1
        self._writer.write_message(
            topic=spec.topic, schema=self._schema(spec.ros_type), message=record.to_ros(),
            log_time=int(log_time_ns), publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=seq,
        )
        self.count += 1
        self._file.check()  # the MCAP writer buffers a chunk: a removed folder must not wait for its flush

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer._writer.add_metadata(name, data)

    def add_json_metadata(self, name: str, payload: Any) -> None:
        """Metadata record ``name`` with one key ``json`` holding ``payload`` serialised."""
        self.add_metadata(name, {"json": json.dumps(payload, sort_keys=True)})

    def close(self) -> Path:
        """Finish the summary, fsync, and rename into place. Returns the final path.

        :raises OutputWriteError: the file system refused the rest (the ``.partial`` is removed).
        """
        self._writer.finish()
        self._file.sync()
        self._file.close()
        return self._lock.commit()

    def abort(self) -> str:
        """Drop the partial file (interrupt or error); the final path is left untouched.

        :returns: what is left, in words (``OUT.partial removed``).
        """
        try:
            self._file.close()
        except Exception:  # noqa: BLE001 - a full disk refuses the buffered rest: the error being handled is the one to report
            pass
        except BaseException:  # a Ctrl-C / SIGTERM during that close: the .partial still goes (measured:
            self._lock.discard()  # demo, SIGTERM as its disk filled, left demo.mcap.partial 1 run in 3)
            raise
        return self._lock.discard()

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
