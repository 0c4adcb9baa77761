"""Everything that touches ``mcap``: standalone .mcap files of the ROS 1 or the ROS 2 profile.

rosbags' AnyReader reads only ROS 2 MCAP inside a bag folder; here the ``mcap`` package reads
the records and the schemas the file carries (``ros1msg``, ``ros2msg``, ``ros2idl``) feed the
rosbags type system that decodes the messages.
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from pathlib import Path
from typing import IO, Any

from rmfcli.bags._rosbags import TypeSystem, normalize_msgtype
from rmfcli.bags.records import RawMessage, TopicInfo
from rmfcli.errors import BagError


class McapBackend:
    """A standalone MCAP file."""

    def __init__(self, path: Path) -> None:
        from mcap.reader import make_reader

        self.path = path
        self._file: IO[bytes] = path.open("rb")
        try:
            self._reader = make_reader(self._file)
            self.profile = self._reader.get_header().profile
            summary = self._reader.get_summary()
        except Exception as err:
            self._file.close()
            raise BagError(
                f"{path}: cannot read it as an MCAP file ({err or type(err).__name__})"
            ) from err
        if self.profile not in ("ros1", "ros2"):
            self._file.close()
            raise BagError(
                f"{path}: MCAP profile {self.profile!r} is not a ROS recording "
                "(expected ros1 or ros2)"
            )
        self.format = f"{self.profile}-mcap"
        self.encoding = "ros1" if self.profile == "ros1" else "cdr"
        self.types = TypeSystem(ros1=self.profile == "ros1")
        self._schemas: dict[int, Any] = {}
        self._channels: dict[int, Any] = {}
        self._counts: dict[int, int] = {}
        self._span = (0, 0)
        if summary is None:
            # No summary section (an unfinished recording): one pass over the records.
            self._scan()
        else:
            self._schemas = dict(summary.schemas)
            self._channels = dict(summary.channels)
            if summary.statistics is not None:
                self._counts = dict(summary.statistics.channel_message_counts)
                st = summary.statistics
                self._span = (
                    int(st.message_start_time),
                    int(st.message_end_time) + 1 if st.message_count else 0,
                )
            else:
                self._scan()
        for sc in self._schemas.values():
            self._register(sc)

    def _scan(self) -> None:
        from mcap.reader import make_reader

        counts: dict[int, int] = {}
        lo, hi = None, None
        try:
            self._file.seek(0)
            for schema, channel, message in make_reader(self._file).iter_messages(
                log_time_order=False
            ):
                if schema is not None:
                    self._schemas[schema.id] = schema
                self._channels[channel.id] = channel
                counts[channel.id] = counts.get(channel.id, 0) + 1
                lo = message.log_time if lo is None else min(lo, message.log_time)
                hi = message.log_time if hi is None else max(hi, message.log_time)
        except Exception as err:
            raise BagError(
                f"{self.path}: MCAP file is truncated or corrupt ({err or type(err).__name__})"
            ) from err
        self._counts = counts
        self._span = (int(lo or 0), int(hi) + 1 if hi is not None else 0)

    def _register(self, schema: Any) -> None:
        text = schema.data.decode("utf-8", errors="replace")
        name = normalize_msgtype(schema.name)
        if schema.encoding in ("ros1msg", "ros2msg"):
            self.types.add_msg(name, text)
        elif schema.encoding == "ros2idl":
            self.types.add_idl(text, name)

    def _msgtype(self, channel: Any) -> str:
        schema = self._schemas.get(channel.schema_id)
        return normalize_msgtype(schema.name) if schema is not None else ""

    def topics(self) -> list[TopicInfo]:
        out: dict[str, list[Any]] = {}
        for cid, ch in self._channels.items():
            entry = out.setdefault(ch.topic, [self._msgtype(ch), 0])
            entry[1] += self._counts.get(cid, 0)
        return [TopicInfo(t, v[0], v[1], self.encoding) for t, v in out.items()]

    def time_span(self) -> tuple[int, int]:
        return self._span

    def messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        from mcap.reader import make_reader

        if topics is not None and not any(ch.topic in topics for ch in self._channels.values()):
            return
        try:
            self._file.seek(0)
            reader = make_reader(self._file)
            for schema, channel, message in reader.iter_messages(
                topics=list(topics) if topics is not None else None, log_time_order=True
            ):
                if schema is not None and schema.id not in self._schemas:
                    self._schemas[schema.id] = schema
                    self._register(schema)
                self._channels.setdefault(channel.id, channel)
                yield RawMessage(
                    channel.topic,
                    self._msgtype(channel),
                    int(message.log_time),
                    message.data,
                    (channel, message),
                )
        except BagError:
            raise
        except Exception as err:
            raise BagError(
                f"{self.path}: MCAP file is truncated or corrupt ({err or type(err).__name__})"
            ) from err

    def schemas_and_channels(self) -> tuple[dict[int, Any], dict[int, Any]]:
        return self._schemas, self._channels

    def close(self) -> None:
        self._file.close()


class McapCopier:
    """Writes an MCAP file of the same profile with the schemas and channels of the source."""

    def __init__(self, path: Path, source: McapBackend) -> None:
        from mcap.writer import CompressionType, Writer

        self._file = path.open("wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile=source.profile, library="rmfcli")
        self._source = source
        self._schema_ids: dict[int, int] = {}
        self._channel_ids: dict[int, int] = {}

    def write(self, raw: RawMessage, data: bytes | memoryview) -> None:
        channel, message = raw.handle
        cid = self._channel_ids.get(channel.id)
        if cid is None:
            schemas, _ = self._source.schemas_and_channels()
            sid = 0
            if channel.schema_id:
                sid = self._schema_ids.get(channel.schema_id, 0)
                if not sid:
                    sc = schemas[channel.schema_id]
                    sid = self._schema_ids[channel.schema_id] = self._writer.register_schema(
                        sc.name, sc.encoding, sc.data
                    )
            cid = self._channel_ids[channel.id] = self._writer.register_channel(
                channel.topic, channel.message_encoding, sid, dict(channel.metadata)
            )
        self._writer.add_message(
            cid,
            log_time=message.log_time,
            data=bytes(data),
            publish_time=message.publish_time,
            sequence=message.sequence,
        )

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


def write_mcap(
    path: Path,
    profile: str,
    schemas: dict[str, tuple[str, bytes]],
    messages: Iterator[tuple[str, str, int, bytes]],
) -> None:
    """Write (topic, schema name, log_ns, serialised bytes) into a new MCAP file.

    ``schemas`` maps a schema name to (encoding, definition bytes); the message encoding is
    ``ros1`` for the ROS 1 profile and ``cdr`` for ROS 2.
    """
    from mcap.writer import Writer

    enc = "ros1" if profile == "ros1" else "cdr"
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile=profile, library="rmfcli")
        sids = {name: w.register_schema(name, e, d) for name, (e, d) in schemas.items()}
        cids: dict[str, int] = {}
        for topic, sname, stamp, data in messages:
            if topic not in cids:
                cids[topic] = w.register_channel(topic, enc, sids[sname])
            w.add_message(cids[topic], log_time=stamp, data=data, publish_time=stamp)
        w.finish()
