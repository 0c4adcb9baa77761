"""The rerun recording of ``rmfcli filter``: kept points, and the removed ones in red (thesis
Fig. 6.3). A ``NullFilterRecorder`` does nothing when no recording is asked for.

All ``rr.*`` calls of the data commands are here.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

KEPT_COLOR = (200, 200, 200)
REMOVED_COLOR = (255, 0, 0)


class NullFilterRecorder:
    """The do-nothing twin."""

    def log_scan(
        self,
        stamp_ns: int,
        frame_id: str,
        kept: npt.NDArray[np.float32],
        removed: npt.NDArray[np.float32],
    ) -> None:
        pass

    def close(self) -> None:
        pass


class FilterRecorder:
    """Writes an .rrd: ``cloud/kept`` and ``cloud/removed`` per scan on the ``stamp`` timeline."""

    def __init__(self, path: Path, description: str) -> None:
        import rerun as rr

        self._rr: Any = rr
        self._rec = rr.RecordingStream("rmfcli-filter")
        self._rec.save(path)
        self._rec.log("description", rr.TextDocument(description), static=True)
        self._rec.log("cloud", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def log_scan(
        self,
        stamp_ns: int,
        frame_id: str,
        kept: npt.NDArray[np.float32],
        removed: npt.NDArray[np.float32],
    ) -> None:
        rr = self._rr
        self._rec.set_time("stamp", timestamp=np.datetime64(int(stamp_ns), "ns"))
        self._rec.log("cloud/kept", rr.Points3D(kept, colors=KEPT_COLOR, radii=0.02))
        self._rec.log("cloud/removed", rr.Points3D(removed, colors=REMOVED_COLOR, radii=0.03))

    def close(self) -> None:
        self._rec.flush()
        self._rec.disconnect()
