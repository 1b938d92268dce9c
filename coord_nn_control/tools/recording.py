"""Recording ROS 2 topics to an MCAP file that rosbag2 reads, and reading it back offline.

:class:`TopicRecorder` subscribes to topics with raw (serialized CDR) subscriptions and writes
each message as rosbag2's MCAP storage plugin does (``rosbag2_storage_mcap``):

* MCAP profile ``ros2``; one schema per message type, named ``pkg/msg/Type``, encoding
  ``ros2msg``, whose data is the complete message definition of :func:`message_definition`;
* one channel per topic (fully qualified name), message encoding ``cdr``, with the channel
  metadata ``offered_qos_profiles`` (YAML list of the publishers' QoS, string enums as metadata
  version 9 writes them) and ``topic_type_hash`` (``RIHS01_...``);
* message ``log_time`` is the receive time on the node's clock, so it is simulation time under
  ``use_sim_time`` (rosbag2's ``recv_timestamp`` with ``--use-sim-time``); ``publish_time`` is
  the DDS source timestamp (system time) as rosbag2's ``send_timestamp``, or the receive time
  if the middleware gives none;
* on :meth:`TopicRecorder.close`, a metadata record ``rosbag2`` with ``serialized_metadata``
  (the bag's metadata as YAML, version 9): rosbag2 reads the file's version from it, without
  it rosbag2 assumes version 8 and would read the QoS policies as integers.

The file is chunked (uncompressed, as rosbag2's default). A chunk goes to disk when it is full
and on :meth:`TopicRecorder.flush`; the footer and indexes are written by
:meth:`TopicRecorder.close`. A process that dies before ``close`` leaves the completed chunks in
the file (readable with ``mcap recover``) and loses the unfinished one.

:func:`read_messages` and :func:`summary` read a file back with the ``mcap`` and
``mcap_ros2`` packages (an offline ``ros2 bag info``).
"""
from __future__ import annotations

import functools
import importlib
import importlib.util
import json
import os
import re
import sys
import threading
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import yaml
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

__all__ = ["RecordingError", "TopicRecorder", "first_publish_time", "message_definition",
           "message_class",
           "qos_profiles_yaml", "read_messages", "summary", "type_hash", "type_name"]

#: rosbag2's delimiter before each dependency of a ``ros2msg`` definition (80 '=').
DEFINITION_DELIMITER = "=" * 80 + "\n"
#: Version of rosbag2's bag metadata written in the ``rosbag2`` metadata record (Jazzy's).
ROSBAG2_METADATA_VERSION = 9
PRIMITIVE_TYPES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8",
                             "int16", "uint16", "int32", "uint32", "int64", "uint64", "string",
                             "wstring"})
_MAX_DEPTH = 50   # rosbag2's ROSBAG2_CPP_LOCAL_MESSAGE_DEFINITION_SOURCE_MAX_RECURSION_DEPTH


class RecordingError(OSError):
    """The MCAP file cannot be created or written; the text names the file and the cause."""


# --- message definitions -----------------------------------------------------------------
def type_name(msg_class: type) -> str:
    """``pkg/msg/Type`` of a generated ROS message class (``sensor_msgs/msg/JointState``)."""
    parts = getattr(msg_class, "__module__", "").split(".")
    if len(parts) < 3 or not hasattr(msg_class, "get_fields_and_field_types"):
        raise TypeError(f"{msg_class!r} is not a generated ROS 2 message class")
    return f"{parts[0]}/{parts[1]}/{msg_class.__name__}"


def message_class(name: str) -> type:
    """The Python class of ``pkg/msg/Type`` (or ``pkg/Type``)."""
    parts = name.split("/")
    if len(parts) not in (2, 3):
        raise ValueError(f"not a ROS message type name: {name!r}")
    module = importlib.import_module(f"{parts[0]}.{parts[1] if len(parts) == 3 else 'msg'}")
    return getattr(module, parts[-1])


@functools.lru_cache(maxsize=None)
def _share_dirs(package: str) -> tuple[Path, ...]:
    """Candidate ``share/<package>`` directories: next to the imported Python package (so the
    definition matches the class in use), the ament index, then ``sys.prefix/share``."""
    found: list[Path] = []
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        spec = None
    for location in (spec.submodule_search_locations or []) if spec else []:
        found += [p / "share" / package for p in Path(location).parents]
    try:
        from ament_index_python.packages import get_package_share_directory
        found.append(Path(get_package_share_directory(package)))
    except (ImportError, LookupError, OSError, ValueError):
        pass
    found.append(Path(sys.prefix) / "share" / package)
    return tuple(p for p in dict.fromkeys(found) if p.is_dir())


def _interface_file(name: str, suffix: str) -> Path:
    """The installed ``share/<pkg>/<ns>/<Type><suffix>`` of ``pkg/Type`` or ``pkg/ns/Type``."""
    parts = name.split("/")
    if len(parts) not in (2, 3) or not all(re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", p)
                                           for p in parts):
        raise ValueError(f"not a ROS message type name: {name!r}")
    package, namespace, base = parts[0], (parts[1] if len(parts) == 3 else "msg"), parts[-1]
    for share in _share_dirs(package):
        path = share / namespace / f"{base}{suffix}"
        if path.is_file():
            return path
    raise LookupError(f"no {namespace}/{base}{suffix} of package {package!r} in "
                      f"{[str(p) for p in _share_dirs(package)]}")


def _dependencies(text: str, package: str) -> set[str]:
    """Non-primitive field types of a .msg text, package-relative names made ``pkg/Type``."""
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        base = re.split(r"[\s\[<]", line, maxsplit=1)[0]   # drop "[N]", "[<=N]", "<=N"
        if base not in PRIMITIVE_TYPES:
            deps.add(base if "/" in base else f"{package}/{base}")
    return deps


@functools.lru_cache(maxsize=None)
def _definition(name: str) -> str:
    seen: set[str] = set()

    def append(dep: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {name} nests too deeply")
        text = _interface_file(dep, ".msg").read_text(encoding="utf-8")
        out = text
        for sub in sorted(_dependencies(text, dep.split("/")[0])):
            if sub not in seen:
                seen.add(sub)
                out += f"\n{DEFINITION_DELIMITER}MSG: {sub}\n" + append(sub, depth - 1)
        return out

    return append(name, _MAX_DEPTH)


def message_definition(msg_type: type | str) -> str:
    """The complete ``ros2msg`` definition of a message type, as rosbag2 stores it.

    The type's installed .msg text, then, depth first in sorted order and each once, every
    type it uses: a line of 80 ``=``, ``MSG: pkg/Type`` and that type's .msg text (rosbag2's
    ``LocalMessageDefinitionSource``). Raises LookupError if a .msg file is not installed.
    """
    return _definition(msg_type if isinstance(msg_type, str) else type_name(msg_type))


@functools.lru_cache(maxsize=None)
def _type_hash(name: str) -> str:
    try:
        hashes = json.loads(_interface_file(name, ".json").read_text())["type_hashes"]
    except (LookupError, OSError, ValueError):
        return ""
    return next((h["hash_string"] for h in hashes if h.get("type_name") == name), "")


def type_hash(msg_type: type | str) -> str:
    """The type's ``RIHS01_...`` hash from its installed .json description ("" if absent)."""
    return _type_hash(msg_type if isinstance(msg_type, str) else type_name(msg_type))


# --- QoS and bag metadata ----------------------------------------------------------------
def _policy(value: Any) -> str:
    return value.name.lower()   # rmw's names: keep_last, best_effort, transient_local, unknown


def _rmw_time(duration: Any) -> dict[str, int]:
    sec, nsec = divmod(duration.nanoseconds, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


class _Dumper(yaml.SafeDumper):
    """Block YAML as yaml-cpp writes it: no anchors, multi-line strings as literal blocks."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


_Dumper.add_representer(str, lambda dumper, s: dumper.represent_scalar(
    "tag:yaml.org,2002:str", s, style="|" if "\n" in s else None))


def _dump(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False)


def qos_profiles_yaml(profiles: Iterable[QoSProfile]) -> str:
    """QoS profiles as rosbag2's ``offered_qos_profiles`` YAML (metadata version 9)."""
    return _dump([{
        "history": _policy(q.history), "depth": q.depth,
        "reliability": _policy(q.reliability), "durability": _policy(q.durability),
        "deadline": _rmw_time(q.deadline), "lifespan": _rmw_time(q.lifespan),
        "liveliness": _policy(q.liveliness),
        "liveliness_lease_duration": _rmw_time(q.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
    } for q in profiles])


# --- recorder ----------------------------------------------------------------------------
TopicSpec = Mapping[str, type] | Iterable[tuple[str, type]]


class TopicRecorder:
    """Records topics of ``node`` into the MCAP file ``path`` until :meth:`close`.

    ``topics`` maps topic names (resolved against the node's namespace) to message classes.
    Subscriptions use ``qos`` (a profile or a depth; default reliable, keep last 100, volatile)
    or ``qos_overrides[topic]``; a reliable subscription does not hear best-effort publishers,
    so give /clock e.g. a best-effort profile. Callbacks may run on any executor thread: writes
    are serialized by a lock. ``counts`` (per resolved topic) and ``dropped`` tell what was
    recorded. Raises :class:`RecordingError` if the file cannot be created.

    Each callback also records every message already waiting on the recorder's subscriptions
    (taken directly, far cheaper than a callback: docs/benchmarks.md, Graph): a recorder
    served one message per callback of rclpy's SingleThreadedExecutor falls behind a fast
    lock-step graph, and the publishers' keep-last histories overwrite what it has not taken.
    """

    def __init__(self, node: Node, path: str | os.PathLike, topics: TopicSpec,
                 qos: QoSProfile | int = 100, *,
                 qos_overrides: Mapping[str, QoSProfile | int] | None = None,
                 callback_group: Any = None, chunk_size: int = 256 * 1024,
                 compression: CompressionType = CompressionType.NONE,
                 ros_distro: str | None = None) -> None:
        items = list(topics.items() if isinstance(topics, Mapping) else topics)
        if not items:
            raise ValueError("TopicRecorder needs at least one topic")
        self._node = node
        self.path = Path(path)
        self._types: dict[str, type] = {}
        qos_by_topic: dict[str, QoSProfile | int] = {}
        overrides = {node.resolve_topic_name(k): v for k, v in (qos_overrides or {}).items()}
        for topic, msg_type in items:
            resolved = node.resolve_topic_name(topic)
            if resolved in self._types:
                raise ValueError(f"topic {resolved} given twice")
            message_definition(msg_type)   # fail on an unknown type before creating the file
            self._types[resolved] = msg_type
            qos_by_topic[resolved] = overrides.get(resolved, qos)
        self.counts: dict[str, int] = dict.fromkeys(self._types, 0)
        self.dropped = 0
        self._ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or "jazzy"
        self._lock = threading.Lock()
        self._closed = False
        self._time_range: tuple[int, int] | None = None
        self._channels: dict[str, int] = {}
        self._qos_yaml: dict[str, str] = {}
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(exc.errno, f"cannot create MCAP file {self.path}: "
                                 f"{exc.strerror or exc}") from exc
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile="ros2", library=f"{LIBRARY_IDENTIFIER} coord_nn_control")
        self._schemas = {name: self._writer.register_schema(
            name, "ros2msg", message_definition(name).encode())
            for name in dict.fromkeys(type_name(t) for t in self._types.values())}
        self._qos = qos_by_topic
        self._subscriptions = []
        try:
            for topic, msg_type in self._types.items():
                self._subscriptions.append(node.create_subscription(
                    msg_type, topic, self._callback(topic), qos_by_topic[topic],
                    callback_group=callback_group, raw=True))
        except BaseException:
            self.close()
            raise

    @property
    def subscriptions(self) -> tuple:
        """The recorder's subscriptions, one per topic."""
        return tuple(self._subscriptions)

    @property
    def topics(self) -> dict[str, str]:
        """Recorded topic (fully qualified) -> type name ``pkg/msg/Type``."""
        return {topic: type_name(t) for topic, t in self._types.items()}

    def matched(self, topics: Iterable[str]) -> bool:
        """Each of ``topics`` (resolved against the node's namespace) has a publisher matched
        to the recorder's subscription, so that it records what they publish from now on."""
        wanted = {self._node.resolve_topic_name(t) for t in topics}
        return all(sub.get_publisher_count() > 0 for topic, sub in
                   zip(self._types, self._subscriptions) if topic in wanted)

    def _callback(self, topic: str):
        def on_message(data: bytes, info: dict) -> None:
            self._write(topic, data, info)
            self.drain()
        return on_message

    def drain(self) -> None:
        """Record the messages waiting on every subscription, in order per topic."""
        for topic, sub in zip(self._types, self._subscriptions):
            try:
                with sub.handle:
                    while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                        self._write(topic, *taken)
            except InvalidHandle:            # destroyed by close()
                return

    def _channel(self, topic: str) -> int:
        """The topic's channel, registered when first needed so that the publishers' offered
        QoS (rosbag2's ``offered_qos_profiles``) are known; the subscription's QoS if none."""
        if topic not in self._channels:
            try:
                profiles = [i.qos_profile for i in self._node.get_publishers_info_by_topic(topic)]
            except Exception:   # the node may be destroyed before the recorder is closed
                profiles = []
            if not profiles:
                qos = self._qos[topic]
                profiles = [qos if isinstance(qos, QoSProfile) else QoSProfile(depth=qos)]
            self._qos_yaml[topic] = qos_profiles_yaml(profiles)
            name = type_name(self._types[topic])
            self._channels[topic] = self._writer.register_channel(
                topic, "cdr", self._schemas[name],
                {"offered_qos_profiles": self._qos_yaml[topic], "topic_type_hash": type_hash(name)})
        return self._channels[topic]

    def _write(self, topic: str, data: bytes, info: Mapping[str, Any]) -> None:
        log_time = self._node.get_clock().now().nanoseconds
        publish_time = info.get("source_timestamp") or log_time
        sequence = (info.get("publication_sequence_number") or 0) & 0xFFFFFFFF
        with self._lock:
            if self._closed:
                return
            try:
                self._writer.add_message(self._channel(topic), log_time, data,
                                         publish_time, sequence)
                self._file.flush()
            except Exception as exc:   # keep the executor (and the simulation) running
                self.dropped += 1
                self._node.get_logger().error(f"recording {topic} to {self.path} failed: {exc}")
                return
            self.counts[topic] += 1
            lo, hi = self._time_range or (log_time, log_time)
            self._time_range = (min(lo, log_time), max(hi, log_time))

    def flush(self) -> None:
        """Write the chunk in progress to the file now (a crash then loses nothing before it)."""
        with self._lock:
            if not self._closed:
                self._writer.flush()

    def _bag_metadata(self) -> str:
        start, end = self._time_range or (0, 0)
        total = sum(self.counts.values())
        times = {"starting_time": {"nanoseconds_since_epoch": start},
                 "duration": {"nanoseconds": end - start}}
        return _dump({
            "version": ROSBAG2_METADATA_VERSION, "storage_identifier": "mcap", **times,
            "message_count": total,
            "topics_with_message_count": [{
                "topic_metadata": {"name": topic, "type": type_name(t),
                                   "serialization_format": "cdr",
                                   "offered_qos_profiles": self._qos_yaml[topic],
                                   "type_description_hash": type_hash(t)},
                "message_count": self.counts[topic]} for topic, t in self._types.items()],
            "compression_format": "", "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [{"path": self.path.name, **times, "message_count": total}],
            "custom_data": {}, "ros_distro": self._ros_distro,
        })

    def close(self) -> None:
        """Stop recording and finish the file (summary, indexes, footer); safe to call again."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for sub in self._subscriptions:
            self._node.destroy_subscription(sub)
        with self._lock:
            try:
                for topic in self._types:   # topics without messages are listed too
                    self._channel(topic)
                self._writer.flush()
                self._writer.add_metadata("rosbag2", {"serialized_metadata": self._bag_metadata()})
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self) -> TopicRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- reading -----------------------------------------------------------------------------
def read_messages(path: str | os.PathLike, topics: Iterable[str] | str | None = None, *,
                  native: bool = False) -> Iterator[tuple[str, int, Any]]:
    """``(topic, log_time_ns, message)`` of an MCAP file, in log-time order.

    Messages are decoded by mcap_ros2 from the file's own definitions (objects with the
    message's fields), or with ``native=True`` deserialized by rclpy into the message classes.
    A file that was never closed (no footer) is read in file order up to its last whole record.
    """
    factory = DecoderFactory()
    with open(path, "rb") as stream:
        reader: McapReader = make_reader(stream)
        try:
            reader.get_summary()
            records = reader.iter_messages(topics=topics)
        except McapError:
            stream.seek(0)
            reader = NonSeekingReader(stream)
            records = reader.iter_messages(topics=topics, log_time_order=False)
        try:
            for schema, channel, message in records:
                if native:
                    decoded = deserialize_message(message.data, message_class(schema.name))
                else:
                    decoded = factory.decoder_for(channel.message_encoding, schema)(message.data)
                yield channel.topic, message.log_time, decoded
        except EndOfFile:
            if not isinstance(reader, NonSeekingReader):
                raise


def first_publish_time(path: str | os.PathLike, topic: str) -> int | None:
    """The ``publish_time`` (ns) of the first message on ``topic`` in the file, or None."""
    with open(path, "rb") as stream:
        for _, _, message in make_reader(stream).iter_messages(topics=[topic]):
            return message.publish_time
    return None


def summary(path: str | os.PathLike) -> dict[str, Any]:
    """What ``ros2 bag info`` shows, from the file's summary section: profile, message count,
    time range (ns) and per topic its type, count, serialization format and offered QoS."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        try:
            header, info = reader.get_header(), reader.get_summary()
        except McapError:
            info = None
    if info is None or info.statistics is None:
        raise ValueError(f"{path} has no summary section (not closed? try `mcap recover`)")
    stats = info.statistics
    return {
        "profile": header.profile, "library": header.library,
        "message_count": stats.message_count,
        "start_ns": stats.message_start_time, "end_ns": stats.message_end_time,
        "duration_ns": stats.message_end_time - stats.message_start_time,
        "topics": {ch.topic: {"type": info.schemas[ch.schema_id].name,
                              "count": stats.channel_message_counts.get(ch.id, 0),
                              "serialization_format": ch.message_encoding,
                              "offered_qos_profiles": ch.metadata.get("offered_qos_profiles", "")}
                   for ch in info.channels.values()},
    }
