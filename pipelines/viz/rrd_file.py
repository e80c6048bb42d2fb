"""Writing a Rerun recording to an ``.rrd`` file so that a failed write is an OSError, never a hang.

Why not Rerun's own file sink (``RecordingStream.save``): it writes on a thread of its own, and
once a write there fails (a full disk, a file-size limit) that thread ends. What comes after is a
race: ``flush()`` raises "File-writer thread shut down prematurely" or waits out its timeout, and
``disconnect()``, or merely dropping the stream, may then wait for ever for the dead thread (seen
under ``ulimit -f 2000``: the build stopped at 0 % CPU in a futex wait, its ``.tmp-PID-build.rrd``
left behind).

So every recording of the project is logged into Rerun's in-memory sink (no thread, no file), and
`RrdWriter.write` drains it to bytes and writes them with plain Python I/O into the caller's
temporary file (`common.atomic.atomic_path`), checking the size on disk before the caller renames
it. A full disk is then an ordinary ``OSError`` (``ENOSPC``, ``EFBIG``) that the commands turn into
a one-line error, and a killed process leaves no recording at all. The file holds what
``save(path, default_blueprint=...)`` would have written: the recording and its default blueprint.
The recordings are small (JPEG frames, subsampled; a mesh capped in triangles), so holding one in
memory until the end costs little.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import Any

import rerun as rr


class RrdWriter:
    """A recording stream logged to memory, written to a file once at the end (see the module)."""

    def __init__(self, application_id: str, recording_id: str, default_blueprint: Any = None) -> None:
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id)
        self._memory = self.rec.memory_recording()
        if default_blueprint is not None:
            # What save(path, default_blueprint=...) sends: the viewer's default, not forced on it.
            self.rec.send_blueprint(default_blueprint, make_active=False, make_default=True)

    def write(self, path: str | Path) -> int:
        """Write everything logged so far to `path` (a temporary name: the caller renames it) and
        end the stream; the bytes written. OSError if the write fails or is short."""
        data = self._memory.drain_as_bytes()
        self.rec.disconnect()
        if not data:
            raise OSError(errno.EIO, "Rerun produced an empty recording", str(path))
        try:
            with open(path, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        except OSError as exc:  # name the file: a failed write() does not
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from None
        on_disk = os.stat(path).st_size
        if on_disk != len(data):
            raise OSError(errno.EIO, f"short write: {on_disk} of {len(data)} bytes on disk", str(path))
        return len(data)
