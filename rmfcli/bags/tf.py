"""A tf frame tree from recorded /tf and /tf_static, with lookups at any stamps.

Each frame has at most one parent. An edge is static (one transform, valid for all time) or
dynamic (samples over time, interpolated: linear in translation, slerp in rotation). Stamps
outside a dynamic edge's samples by more than ``max_extrapolation_ns`` give no transform.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError
from rmfcli.geometry import interpolate_poses, make_transform

DEFAULT_MAX_EXTRAPOLATION_NS = 100_000_000


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    translations: list[tuple[float, float, float]] = field(default_factory=list)
    rotations: list[tuple[float, float, float, float]] = field(default_factory=list)


class TfTree:
    """Frames and the transforms between them.

    Build it with ``add`` for every transform of every message (static ones flagged), then
    ``lookup``.
    """

    def __init__(self, max_extrapolation_ns: int = DEFAULT_MAX_EXTRAPOLATION_NS) -> None:
        self._edges: dict[str, _Edge] = {}
        self._arrays: dict[
            str, tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]
        ] = {}
        self.max_extrapolation_ns = max_extrapolation_ns

    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        translation: Iterable[float],
        rotation_xyzw: Iterable[float],
        *,
        static: bool,
    ) -> None:
        """Record ``T_parent_child`` at ``stamp_ns``; a static edge keeps only its last value."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            # A frame re-parented (or turned from static to dynamic): the latest wins.
            edge = self._edges[child] = _Edge(parent, static)
        if static:
            edge.stamps, edge.translations, edge.rotations = [], [], []
        edge.stamps.append(int(stamp_ns))
        edge.translations.append(tuple(float(v) for v in translation))  # type: ignore[arg-type]
        edge.rotations.append(tuple(float(v) for v in rotation_xyzw))  # type: ignore[arg-type]
        self._arrays.pop(child, None)

    @property
    def frames(self) -> set[str]:
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def parent(self, frame: str) -> str | None:
        edge = self._edges.get(frame.lstrip("/"))
        return edge.parent if edge else None

    def is_static(self, frame: str) -> bool:
        """True when ``frame``'s edge to its parent is static."""
        edge = self._edges.get(frame.lstrip("/"))
        return bool(edge and edge.static)

    def has_dynamic(self) -> bool:
        return any(not e.static for e in self._edges.values())

    def ancestors(self, frame: str) -> list[str]:
        """``frame`` and its ancestors up to the root, in that order."""
        chain = [frame.lstrip("/")]
        while (p := self.parent(chain[-1])) is not None:
            if p in chain:
                raise BagError(
                    f"tf frames form a loop through {p!r}; the recording is inconsistent"
                )
            chain.append(p)
        return chain

    def static_root(self, frame: str) -> str:
        """The highest frame reached from ``frame`` through static edges only."""
        f = frame.lstrip("/")
        while self.is_static(f):
            f = self._edges[f].parent
        return f

    def root(self, frame: str) -> str:
        return self.ancestors(frame)[-1]

    def _edge_at(
        self, child: str, stamps: npt.NDArray[np.int64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
        edge = self._edges[child]
        if child not in self._arrays:
            order = np.argsort(np.asarray(edge.stamps, dtype=np.int64), kind="stable")
            self._arrays[child] = (
                np.asarray(edge.stamps, dtype=np.int64)[order],
                np.asarray(edge.translations, dtype=np.float64)[order],
                np.asarray(edge.rotations, dtype=np.float64)[order],
            )
        t, p, q = self._arrays[child]
        if edge.static:
            return np.broadcast_to(make_transform(q[0], p[0]), (len(stamps), 4, 4)).copy(), np.ones(
                len(stamps), dtype=bool
            )
        pos, quat, valid = interpolate_poses(
            t, p, q, stamps, max_extrapolation_ns=self.max_extrapolation_ns
        )
        T = make_transform(np.where(valid[:, None], quat, (0.0, 0.0, 0.0, 1.0)), np.nan_to_num(pos))
        return T, valid

    def _to_ancestor(
        self, frame: str, ancestor: str, stamps: npt.NDArray[np.int64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
        """T_ancestor_frame at each stamp."""
        T = np.broadcast_to(np.eye(4), (len(stamps), 4, 4)).copy()
        valid = np.ones(len(stamps), dtype=bool)
        f = frame
        while f != ancestor:
            T_edge, v = self._edge_at(f, stamps)
            T = T_edge @ T
            valid &= v
            f = self._edges[f].parent
        return T, valid

    def lookup(
        self, target: str, source: str, stamps_ns: npt.ArrayLike
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
        """``T_target_source`` at each stamp.

        Returns:
            (M, 4, 4) transforms and (M,) bool valid (False where a dynamic edge has no sample
            near the stamp; those transforms are meaningless).

        Raises:
            BagError: the frames are not connected, naming the frames that exist.
        """
        target, source = target.lstrip("/"), source.lstrip("/")
        stamps = np.atleast_1d(np.asarray(stamps_ns, dtype=np.int64))
        up_s = self.ancestors(source)
        up_t = self.ancestors(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise BagError(
                f"tf has no chain from {source!r} to {target!r}; frames in the bag: "
                f"{', '.join(sorted(self.frames)) or 'none'}"
            )
        T_c_s, v_s = self._to_ancestor(source, common, stamps)
        T_c_t, v_t = self._to_ancestor(target, common, stamps)
        from rmfcli.geometry import invert_transform

        return invert_transform(T_c_t) @ T_c_s, v_s & v_t

    def describe(self) -> list[str]:
        """One "parent → child (static|dynamic, n samples)" line per edge."""
        return [
            f"{e.parent} → {c} ({'static' if e.static else f'dynamic, {len(e.stamps)} samples'})"
            for c, e in sorted(self._edges.items())
        ]
