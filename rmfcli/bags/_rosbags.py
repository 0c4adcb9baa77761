"""Everything that touches ``rosbags``: ROS 1 bags, ROS 2 bags (folders and bare .db3), the
message type system (also used to decode MCAP messages), and the writers for ROS 1 and ROS 2.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import Any

from rmfcli.bags.records import RawMessage, TopicInfo
from rmfcli.errors import BagError


def normalize_msgtype(name: str) -> str:
    """``pkg/Type`` (ROS 1 spelling) → ``pkg/msg/Type``; ROS 2 names unchanged."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


# velodyne_msgs (ros-drivers/velodyne, the same text in ROS 1 and ROS 2): rosbags' stores lack
# it, and ROS 2 bags recorded before Iron carry no definitions, so a raw-packet bag would be
# unreadable without these. Each packet is one 1206-byte UDP payload and its receive stamp.
VELODYNE_MSGS = {
    "velodyne_msgs/msg/VelodynePacket": "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": (
        "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n"
    ),
}


def _ros1_text(text: str) -> str:
    """A ROS 2 .msg text in ROS 1 spelling (``time``, ``Header``)."""
    return text.replace("builtin_interfaces/Time", "time").replace("std_msgs/Header", "Header")


class TypeSystem:
    """A rosbags typestore filled from the definitions a bag carries (or a default store)."""

    def __init__(self, ros1: bool) -> None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros1 = ros1
        self._store = get_typestore(Stores.EMPTY)
        self._default = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
        for name, text in VELODYNE_MSGS.items():
            self._default.register(get_types_from_msg(_ros1_text(text) if ros1 else text, name))
        self._known: set[str] = set()

    def add_msg(self, msgtype: str, text: str) -> None:
        """Register a ``.msg`` definition (ROS 1 connection header or MCAP ros1msg/ros2msg)."""
        from rosbags.typesys import get_types_from_msg

        if msgtype in self._known or not text:
            return
        try:
            self._store.register(get_types_from_msg(text, msgtype))
        except Exception as err:  # rosbags raises several unrelated types for bad text
            raise BagError(f"cannot parse the message definition of {msgtype}: {err}") from err
        self._known.add(msgtype)

    def add_idl(self, text: str, msgtype: str) -> None:
        """Register an IDL definition (MCAP ros2idl), possibly several concatenated."""
        from rosbags.typesys import get_types_from_idl

        if msgtype in self._known:
            return
        sep = "=" * 80 + "\n"
        parts = (
            [p.split("\n", 1)[1] for p in text.split(sep)[1:]] if text.startswith(sep) else [text]
        )
        try:
            for idl in parts:
                self._store.register(get_types_from_idl(idl))
        except Exception as err:
            raise BagError(f"cannot parse the IDL definition of {msgtype}: {err}") from err
        self._known.add(msgtype)

    def _store_for(self, msgtype: str) -> Any:
        if msgtype in self._known or msgtype in self._store.fielddefs:
            return self._store
        if msgtype in self._default.fielddefs:
            return self._default
        raise BagError(
            f"the bag does not define message type {msgtype} and rmfcli does not know it"
        )

    def deserialize(self, data: bytes | memoryview, msgtype: str) -> Any:
        store = self._store_for(msgtype)
        try:
            if self.ros1:
                return store.deserialize_ros1(data, msgtype)
            return store.deserialize_cdr(data, msgtype)
        except Exception as err:
            raise BagError(
                f"cannot decode a {msgtype} message ({err}); the bag may be corrupt"
            ) from err

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        store = self._store_for(msgtype)
        if self.ros1:
            return bytes(store.serialize_ros1(msg, msgtype))
        return bytes(store.serialize_cdr(msg, msgtype))


def _reader_error(path: Path, what: str, err: Exception) -> BagError:
    detail = str(err.args[0]) if err.args else type(err).__name__
    return BagError(f"{path}: cannot read it as a {what} ({detail})")


class _IndexedReader:
    """What the rosbags ROS 1 and ROS 2 readers answer alike from their index."""

    _reader: Any
    encoding: str
    kind: str  # what the file is, for error messages
    path: Path

    def topics(self) -> list[TopicInfo]:
        counts: dict[str, list[Any]] = {}
        for c in self._reader.connections:
            entry = counts.setdefault(c.topic, [c.msgtype, 0])
            entry[1] += c.msgcount
        return [
            TopicInfo(t, normalize_msgtype(v[0]), v[1], self.encoding) for t, v in counts.items()
        ]

    def time_span(self) -> tuple[int, int]:
        if not self._reader.message_count:
            return 0, 0
        return int(self._reader.start_time), int(self._reader.end_time)

    def messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if topics is not None and not conns:
            return
        try:
            for c, t, data in self._reader.messages(connections=conns):
                yield RawMessage(c.topic, normalize_msgtype(c.msgtype), int(t), data, c)
        except Exception as err:
            raise _reader_error(self.path, f"{self.kind} (truncated or corrupt?)", err) from err

    def close(self) -> None:
        self._reader.close()


class Ros1BagBackend(_IndexedReader):
    """A ROS 1 bag (v2.0; uncompressed, bz2 or lz4 chunks)."""

    format = "ros1-bag"
    encoding = "ros1"
    kind = "ROS 1 bag"

    def __init__(self, path: Path) -> None:
        from rosbags.rosbag1 import Reader

        self.path = path
        self._reader = Reader(path)
        try:
            self._reader.open()
        except Exception as err:
            raise _reader_error(
                path, "ROS 1 bag (truncated, unindexed or not a bag?)", err
            ) from err
        self.types = TypeSystem(ros1=True)
        for c in self._reader.connections:
            self.types.add_msg(c.msgtype, c.msgdef.data)

    def compression(self) -> str | None:
        """Chunk compression of the first chunk: None, 'bz2' or 'lz4'."""
        from rosbags.rosbag1 import reader as r1

        names = {v: k for k, v in r1.decompressors.items()}
        for chunk in getattr(self._reader, "chunks", {}).values():
            name = names.get(chunk.decompressor)
            return None if name in (None, "none") else name
        return None


def _storage_id(folder: Path) -> str:
    """The storage plugin a ROS 2 bag folder names in its metadata.yaml."""
    import yaml

    try:
        meta = yaml.safe_load((folder / "metadata.yaml").read_text())
        return str(meta["rosbag2_bagfile_information"]["storage_identifier"])
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagError(f"{folder}/metadata.yaml: not a ROS 2 bag description ({err})") from err


class Ros2DirBackend(_IndexedReader):
    """A ROS 2 bag folder (metadata.yaml + sqlite3 or mcap storage)."""

    encoding = "cdr"
    kind = "ROS 2 bag"

    def __init__(self, path: Path) -> None:
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.rosbag2 import Reader

        self.path = path
        self._reader = Reader(path)
        try:
            self._reader.open()
        except Exception as err:
            raise _reader_error(path, "ROS 2 bag folder", err) from err
        self.storage = _storage_id(path)
        self.format = "ros2-mcap" if self.storage == "mcap" else "ros2-sqlite3"
        self.types = TypeSystem(ros1=False)
        for c in self._reader.connections:
            if c.msgdef.format == MessageDefinitionFormat.MSG:
                self.types.add_msg(c.msgtype, c.msgdef.data)
            elif c.msgdef.format == MessageDefinitionFormat.IDL:
                self.types.add_idl(c.msgdef.data, c.msgtype)


class Db3Backend:
    """A bare ROS 2 sqlite3 file (.db3) without its metadata.yaml, read with sqlite3."""

    format = "ros2-sqlite3"
    encoding = "cdr"

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._db = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)
            rows = self._db.execute(
                "SELECT id, name, type, serialization_format FROM topics"
            ).fetchall()
            stats = self._db.execute(
                "SELECT topic_id, COUNT(*), MIN(timestamp), MAX(timestamp) FROM messages "
                "GROUP BY topic_id"
            ).fetchall()
        except sqlite3.Error as err:
            raise _reader_error(path, "ROS 2 sqlite3 bag", err) from err
        self._topics = {int(r[0]): (str(r[1]), str(r[2]), str(r[3])) for r in rows}
        self._stats = {int(s[0]): (int(s[1]), int(s[2]), int(s[3])) for s in stats}
        self.types = TypeSystem(ros1=False)
        try:
            defs = self._db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ).fetchall()
        except sqlite3.Error:
            defs = []  # before ROS 2 Iron the file carries no definitions
        for typ, enc, text in defs:
            if enc == "ros2msg":
                self.types.add_msg(typ, text)
            elif enc == "ros2idl":
                self.types.add_idl(text, typ)
        for _, (name, _typ, fmt) in self._topics.items():
            if fmt != "cdr":
                raise BagError(
                    f"{path}: topic {name} is serialised as {fmt!r}; only cdr is supported"
                )

    def topics(self) -> list[TopicInfo]:
        return [
            TopicInfo(name, normalize_msgtype(typ), self._stats.get(i, (0, 0, 0))[0], self.encoding)
            for i, (name, typ, _) in self._topics.items()
        ]

    def time_span(self) -> tuple[int, int]:
        if not self._stats:
            return 0, 0
        return min(s[1] for s in self._stats.values()), max(s[2] for s in self._stats.values()) + 1

    def messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        ids = [i for i, t in self._topics.items() if topics is None or t[0] in topics]
        if not ids:
            return
        query = (
            "SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN "
            f"({','.join('?' * len(ids))}) ORDER BY timestamp"
        )
        try:
            for tid, stamp, data in self._db.execute(query, ids):
                name, typ, _ = self._topics[tid]
                yield RawMessage(name, normalize_msgtype(typ), int(stamp), data, tid)
        except sqlite3.Error as err:
            raise _reader_error(self.path, "ROS 2 sqlite3 bag", err) from err

    def close(self) -> None:
        self._db.close()


# --- writers ----------------------------------------------------------------------------------


class Ros1BagCopier:
    """Writes a ROS 1 bag with the connections of a source ROS 1 bag."""

    def __init__(self, path: Path, source: Ros1BagBackend) -> None:
        from rosbags.rosbag1 import Writer

        self._writer = Writer(path)
        comp = source.compression()
        if comp == "lz4":
            self._writer.set_compression(Writer.CompressionFormat.LZ4)
        elif comp == "bz2":
            self._writer.set_compression(Writer.CompressionFormat.BZ2)
        self._writer.open()
        self._conns: dict[int, Any] = {}

    def write(self, raw: RawMessage, data: bytes | memoryview) -> None:
        c = raw.handle
        out = self._conns.get(c.id)
        if out is None:
            out = self._conns[c.id] = self._writer.add_connection(
                c.topic,
                c.msgtype,
                msgdef=c.msgdef.data,
                md5sum=c.digest,
                callerid=c.ext.callerid,
                latching=c.ext.latching,
            )
        self._writer.write(out, raw.log_ns, data)

    def close(self) -> None:
        self._writer.close()


class Ros2Copier:
    """Writes a ROS 2 bag folder (same storage) with the topics of a ROS 2 source."""

    def __init__(self, path: Path, source: Ros2DirBackend | Db3Backend) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = (
            StoragePlugin.MCAP
            if getattr(source, "storage", "sqlite3") == "mcap"
            else StoragePlugin.SQLITE3
        )
        self._writer = Writer(path, version=8, storage_plugin=plugin)
        self._writer.open()
        self._source = source
        self._conns: dict[str, Any] = {}

    def write(self, raw: RawMessage, data: bytes | memoryview) -> None:
        out = self._conns.get(raw.topic)
        if out is None:
            kwargs: dict[str, Any] = {}
            h = raw.handle
            if hasattr(h, "ext"):
                kwargs["offered_qos_profiles"] = h.ext.offered_qos_profiles
                if h.msgdef.data:
                    kwargs["msgdef"] = h.msgdef.data
                    kwargs["rihs01"] = h.digest or None
            if "msgdef" not in kwargs:
                kwargs["typestore"] = self._source.types._store_for(raw.msgtype)
            out = self._conns[raw.topic] = self._writer.add_connection(
                raw.topic, raw.msgtype, **kwargs
            )
        self._writer.write(out, raw.log_ns, data)

    def close(self) -> None:
        self._writer.close()


def write_ros1_bag(
    path: Path,
    messages: Iterator[tuple[str, str, int, Any]],
    compression: str | None = None,
    latched: Collection[str] = (),
) -> None:
    """Write (topic, msgtype, log_ns, message object) tuples into a new ROS 1 bag (Noetic types)."""
    from rosbags.rosbag1 import Writer

    store = ros1_types()
    writer = Writer(path)
    if compression == "lz4":
        writer.set_compression(Writer.CompressionFormat.LZ4)
    elif compression == "bz2":
        writer.set_compression(Writer.CompressionFormat.BZ2)
    conns: dict[str, Any] = {}
    with writer:
        for topic, msgtype, stamp, msg in messages:
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = writer.add_connection(
                    topic, msgtype, typestore=store, latching=1 if topic in latched else None
                )
            writer.write(conn, stamp, store.serialize_ros1(msg, msgtype))


_ROS1_STORE: Any = None


def ros1_types() -> Any:
    """The ROS 1 Noetic typestore plus tf2_msgs/TFMessage and velodyne_msgs (which rosbags'
    Noetic store lacks), for building messages (rosbags message classes)."""
    global _ROS1_STORE
    if _ROS1_STORE is None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS1_NOETIC)
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
        for name, text in VELODYNE_MSGS.items():
            store.register(get_types_from_msg(_ros1_text(text), name))
        _ROS1_STORE = store
    return _ROS1_STORE
