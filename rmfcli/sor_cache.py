"""SOR keep masks of a recording's scans and their cache on disk — the one owner of both.

A replay, a map and the bundled dataset's pre-filtering all ask ``SorMasks`` for scan ``i``'s
mask; it answers from memory, from the cache, or by filtering the scan. The cache is a folder
per bag, topic and SOR setting (``sor_cache_file``), holding the masks bit-packed in chunks of
``CHUNK_SCANS`` scans, so that neither memory nor one write grows with the length of the
flight: at most one chunk of new masks and one read chunk are held at a time.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from rmfcli.filtering import SorParams, sor_masks, statistical_outlier_removal
from rmfcli.recording import Recording

CHUNK_SCANS = 256
Mask = npt.NDArray[np.bool_]


def sor_cache_file(recording: Recording, sor: SorParams | None) -> Path | None:
    """The cache folder of this bag's SOR masks under these settings (None without SOR).

    The key holds the bag's resolved path, size and modification time, so an edited or
    regenerated bag gets new masks.
    """
    if sor is None:
        return None
    from rmfcli.cache import cache_dir

    src = Path(recording.source).resolve()
    # A ROS 2 bag folder changes with its metadata.yaml; a folder of frames with its listing.
    target = src / "metadata.yaml" if (src / "metadata.yaml").is_file() else src
    st = target.stat()
    key = json.dumps(
        [str(src), st.st_size, st.st_mtime_ns, recording.cloud_topic, sor.to_dict()],
        sort_keys=True,
    )
    return cache_dir() / "sor-masks" / hashlib.sha1(key.encode()).hexdigest()[:16]


class SorMasks:
    """SOR keep masks of a recording's scans, each computed at most once.

    Args:
        recording: the scans.
        sor: the settings, or None for no filtering (every point kept).
        cache_file: the cache folder (``sor_cache_file``) to read masks from and write new
            ones to, or None to keep only the masks of the current chunk in memory.
    """

    def __init__(
        self, recording: Recording, sor: SorParams | None, cache_file: Path | None = None
    ) -> None:
        self._recording = recording
        self._counts = recording.point_counts
        self.sor = sor
        self.cache_file = cache_file
        self._read: tuple[int, dict[int, Mask]] = (-1, {})  # one chunk read from the cache
        self._new: tuple[int, dict[int, Mask]] = (-1, {})  # new masks of one chunk
        self._computed = 0
        self.seconds = 0.0

    @classmethod
    def of(cls, recording: Recording, sor: SorParams | None, *, cached: bool = True) -> SorMasks:
        """The masks of ``recording`` under ``sor``, read from and written to its cache
        folder (``sor_cache_file``) unless ``cached`` is False: how every caller gets them."""
        return cls(recording, sor, sor_cache_file(recording, sor) if cached else None)

    def __call__(self, index: int) -> Mask:
        """(N_i,) bool: the points of scan ``index`` that SOR keeps."""
        if self.sor is None:
            return np.ones(int(self._counts[index]), dtype=bool)
        chunk = index // CHUNK_SCANS
        if self._new[0] == chunk and index in self._new[1]:
            return self._new[1][index]
        if self._read[0] != chunk:
            self._read = (chunk, self._load(chunk))
        mask = self._read[1].get(index)
        if mask is None:
            t0 = time.perf_counter()
            mask = statistical_outlier_removal(self._recording.clouds[index], self.sor).keep
            self.seconds += time.perf_counter() - t0
            self.put(index, mask)
        return mask

    def put(self, index: int, mask: Mask) -> None:
        """Store a mask computed elsewhere (``rmfcli.filtering``'s parallel SOR)."""
        if len(mask) != self._counts[index]:
            raise ValueError(
                f"scan {index}: a mask of {len(mask)} for {self._counts[index]} points"
            )
        chunk = index // CHUNK_SCANS
        if self._new[0] != chunk:
            self.save()
            self._new = (chunk, {})
        self._new[1][index] = mask
        self._computed += 1

    def missing(self) -> list[int]:
        """The scans with no mask in the cache yet (every scan without a cache)."""
        out: list[int] = []
        for chunk in range((len(self._counts) + CHUNK_SCANS - 1) // CHUNK_SCANS):
            have = self._load(chunk)
            if self._new[0] == chunk:
                have = {**have, **self._new[1]}
            stop = min(len(self._counts), (chunk + 1) * CHUNK_SCANS)
            out.extend(i for i in range(chunk * CHUNK_SCANS, stop) if i not in have)
        return out

    def fill(self, workers: int | None = None) -> int:
        """Filter every scan the cache lacks, on ``workers`` cores (None: every one), into the
        cache; returns how many. Without a cache there is nowhere to keep them: nothing."""
        if self.cache_file is None or self.sor is None:
            return 0
        todo = self.missing()
        t0 = time.perf_counter()
        for index, mask in zip(
            todo, _masks_of(self._recording, todo, self.sor, workers), strict=True
        ):
            self.put(index, mask)
        self.save()
        self.seconds += time.perf_counter() - t0
        return len(todo)

    @property
    def computed(self) -> int:
        """Scans filtered in this run (not read from the cache)."""
        return self._computed

    def save(self) -> None:
        """Write the new masks of the current chunk into the cache (atomically)."""
        chunk, new = self._new
        if self.cache_file is None or not new:
            self._new = (-1, {})
            return
        from rmfcli.outputs import atomic_path

        masks = {**self._load(chunk), **new}
        index = np.asarray(sorted(masks), dtype=np.int64)
        width = max(int(self._counts[i]) for i in index)
        packed = np.zeros((len(index), (width + 7) // 8), dtype=np.uint8)
        for row, i in enumerate(index):
            bits = np.packbits(masks[int(i)])
            packed[row, : len(bits)] = bits
        self.cache_file.mkdir(parents=True, exist_ok=True)
        with atomic_path(self._chunk_path(chunk)) as tmp, tmp.open("wb") as f:
            np.savez(f, index=index, counts=self._counts[index], packed=packed)
        if self._read[0] == chunk:
            self._read = (chunk, masks)
        self._new = (-1, {})

    def _chunk_path(self, chunk: int) -> Path:
        assert self.cache_file is not None
        return self.cache_file / f"chunk-{chunk:06d}.npz"

    def _load(self, chunk: int) -> dict[int, Mask]:
        if self.cache_file is None:
            return {}
        path = self._chunk_path(chunk)
        if not path.is_file():
            return {}
        try:
            with np.load(path) as data:
                index, counts, packed = data["index"], data["counts"], data["packed"]
                if np.any(counts != self._counts[index]):
                    return {}  # another recording's masks: recomputed, never trusted
                return {
                    int(i): np.unpackbits(row, count=int(n)).astype(bool)
                    for i, n, row in zip(index, counts, packed, strict=True)
                }
        except (OSError, KeyError, ValueError, IndexError):
            return {}  # a stale or broken cache is recomputed, never trusted


def sor_skipped_scans(recording: Recording, sor: SorParams | None) -> int:
    """Scans that SOR passes through unfiltered by its small-cloud rule (``rmfcli.filtering``:
    fewer points than one neighbourhood, but not none); 0 without SOR."""
    if sor is None:
        return 0
    counts = recording.point_counts
    return int(((counts > 0) & (counts < sor.neighbourhood)).sum())


def scan_warnings(recording: Recording, sor: SorParams | None) -> list[str]:
    """What the settings do to this recording's scans that the user should know: today, SOR
    skipped on small clouds. (Empty scans are in ``recording.warnings``.)"""
    skipped = sor_skipped_scans(recording, sor)
    if not skipped or sor is None:
        return []
    return [
        f"SOR skipped on {skipped} of {len(recording.clouds)} scans: they hold fewer than "
        f"{sor.neighbourhood} points (one neighbourhood at --sor-k {sor.k}), so the small-cloud "
        "rule passes them through unfiltered (docs/data.md)"
    ]


def prefilter(path: Path, sor: SorParams | None = None, workers: int | None = None) -> int:
    """Compute the SOR masks of every scan of ``path`` into the cache, on ``workers`` cores
    (None: every one); returns how many were new.

    The bundled flight is generated once and replayed often (the demo, the benchmark): doing
    its default filtering at generation time, as a recording pipeline would store a filtered
    topic, lets every replay of it run from filtered scans. Other settings, or other bags, are
    filtered on first use by the replay itself.
    """
    from rmfcli.recording import load_recording

    sor = sor or SorParams()
    recording = load_recording(path)
    try:
        return SorMasks.of(recording, sor).fill(workers)
    finally:
        recording.close()


def _masks_of(
    recording: Recording, indices: list[int], sor: SorParams, workers: int | None
) -> Iterator[Mask]:
    """The keep masks of ``indices``' scans, in order, on ``workers`` cores."""
    return sor_masks((recording.clouds[i] for i in indices), sor, workers)
