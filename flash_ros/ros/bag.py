"""rosbag2 (MCAP) input and output of object tables, predictions, map markers and metadata.

Why a module of its own: the converter writes bags, replay, the evaluator and the tests read
them, and all must agree on topics, QoS and the codec. Bags are written with rosbags'
`Writer` (storage plugin MCAP, zstd chunk compression by default) into a temporary folder
next to the target and renamed into place only when complete, so a failure never leaves a
partial bag where a user expects one.

Topics (see docs/data.md): `/objects` (one message per frame, log time = header stamp; by
`fmt`: `table` a PointCloud2 object table, `flash` a flash_msgs/TrackedObjects, `autoware` an
autoware_perception_msgs/TrackedObjects; the MCAP file embeds the schema of each),
`/map/markers` (MarkerArray of lane centre lines, latched) and `/flash/metadata` (std_msgs/String JSON,
latched). Latched topics are offered with
transient-local durability, so `ros2 bag play` and our `replay` re-create them latched.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer

from flash_ros.frame import Frame, Predictions
from flash_ros.ros import codec

OBJECTS_TOPIC = '/objects'
MARKERS_TOPIC = '/map/markers'
METADATA_TOPIC = '/flash/metadata'
PREDICTIONS_TOPIC = '/predictions'

#: Object formats of a bag's /objects topic: format -> message type.
FORMATS = {'table': codec.POINTCLOUD2, 'flash': 'flash_msgs/msg/TrackedObjects',
           'autoware': 'autoware_perception_msgs/msg/TrackedObjects'}
FLASH_PREDICTIONS = 'flash_msgs/msg/PredictedAgents'
AUTOWARE_PREDICTIONS = 'autoware_perception_msgs/msg/PredictedObjects'


def register_types() -> None:
    """Register the flash_msgs and, where installed, Autoware's types in the codec's typestore (idempotent).

    Without autoware_perception_msgs the table and flash formats still work; the autoware format's own
    encoders and decoders register it and raise FileNotFoundError (saying how to build it) there.
    """
    from flash_ros.ros import autoware, typed

    typed.register(codec.TYPESTORE)
    try:
        autoware.register(codec.TYPESTORE)
    except FileNotFoundError:
        pass


def encode_frame(frame: Frame, fmt: str = 'table') -> bytes:
    """CDR bytes of one frame in a bag format (FORMATS)."""
    if fmt == 'table':
        return codec.encode_objects(frame)
    if fmt == 'flash':
        from flash_ros.ros import typed
        return typed.encode_tracked_objects(frame)
    if fmt == 'autoware':
        from flash_ros.ros import autoware
        return autoware.encode_tracked_objects(frame)
    raise BagError(f'unknown object format {fmt!r} (one of {", ".join(FORMATS)})')


def decode_frame(data: bytes, msgtype: str, *, stats: dict | None = None, what: str = 'objects',
                 ids=None) -> Frame:
    """A Frame from the CDR bytes of any object format; `ids` (autoware.UuidIds) maps Autoware UUIDs."""
    if msgtype == codec.POINTCLOUD2:
        return codec.decode_objects(data, stats=stats, what=what)
    if msgtype == FORMATS['flash']:
        from flash_ros.ros import typed
        return typed.decode_tracked_objects(data, stats=stats, what=what)
    if msgtype == FORMATS['autoware']:
        from flash_ros.ros import autoware
        ids = ids if ids is not None else autoware.UuidIds(drop_after=float('inf'), embedded_ids=True)
        return autoware.decode_tracked(data, ids, stats=stats, what=what)
    raise BagError(f'{what}: {msgtype} is not an object format (one of {", ".join(FORMATS.values())})')

_ZERO = QosTime(sec=0, nsec=0)
_INF = QosTime(sec=9223372036, nsec=854775807)  # rmw's "infinite" duration


def qos(latched: bool, depth: int = 10) -> Qos:
    """Reliable QoS, transient-local (latched, depth 1) or volatile."""
    return Qos(history=QosHistory.KEEP_LAST, depth=1 if latched else depth, reliability=QosReliability.RELIABLE,
               durability=QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               deadline=_INF, lifespan=_INF, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=_INF, avoid_ros_namespace_conventions=False)


class BagError(RuntimeError):
    """A bag that cannot be written or read as expected."""


class BagWriter:
    """Context manager writing raw CDR messages into a new MCAP bag through a temporary folder.

    On a clean exit the temporary bag is renamed to `path`; on an exception it is deleted
    and `path` is left untouched (an existing `path` is only replaced if `overwrite`).
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False, compress: bool = True):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise BagError(f'{self.path}: output bag exists (remove it or pass overwrite)')
        self.overwrite = overwrite
        # the bag is built as tmp/<name> so that its .mcap file already has the final name
        self.tmp = self.path.with_name(f'.{self.path.name}.tmp-{os.getpid()}')
        self.tmp_bag = self.tmp / self.path.name
        self.compress = compress
        self._writer: Writer | None = None
        self._conns: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> BagWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        self.tmp.mkdir()
        self._writer = Writer(self.tmp_bag, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def add_topic(self, topic: str, msgtype: str, *, latched: bool = False) -> None:
        assert self._writer is not None, 'BagWriter used outside its with block'
        self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=codec.TYPESTORE,
                                                         offered_qos_profiles=[qos(latched)])
        self.counts[topic] = 0

    def write(self, topic: str, stamp_ns: int, data: bytes) -> None:
        assert self._writer is not None
        self._writer.write(self._conns[topic], stamp_ns, data)
        self.counts[topic] += 1

    def __exit__(self, exc_type, exc, tb) -> bool:
        writer, self._writer = self._writer, None
        if exc_type is None:
            try:
                writer.close()
                if self.path.exists():
                    shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
                self.tmp_bag.rename(self.path)
                self.tmp.rmdir()
            except BaseException:
                shutil.rmtree(self.tmp, ignore_errors=True)
                raise
        else:
            try:
                writer.abort()
            finally:
                shutil.rmtree(self.tmp, ignore_errors=True)
        return False


def write_bag(path: str | Path, frames: Iterable[Frame], *, site: str | None = None, metadata: dict | None = None,
              roadmap=None, topic: str = OBJECTS_TOPIC, overwrite: bool = False, compress: bool = True,
              on_frame: Callable[[Frame], None] | None = None, fmt: str = 'table') -> dict[str, int]:
    """Write frames (plus latched metadata JSON and, with a roadmap, lane markers) into a new MCAP bag.

    `fmt` (FORMATS) is the message type of the objects topic; it is stored in the metadata too.

    The latched messages get the first frame's stamp, so every reader sees them first.
    `on_frame` is called after each frame is written (progress bars). Returns the message
    count of each topic. Raises BagError for an empty frame stream (nothing is left behind).
    """
    if fmt not in FORMATS:
        raise BagError(f'unknown object format {fmt!r} (one of {", ".join(FORMATS)})')
    if fmt != 'table':
        register_types()
    meta = dict(metadata or {})
    meta['format'] = fmt
    if site is not None:
        meta.setdefault('site', site)
    with BagWriter(path, overwrite=overwrite, compress=compress) as bag:
        bag.add_topic(topic, FORMATS[fmt])
        bag.add_topic(METADATA_TOPIC, codec.STRING, latched=True)
        if roadmap is not None:
            bag.add_topic(MARKERS_TOPIC, codec.MARKER_ARRAY, latched=True)
        first = True
        last_ns = None
        for frame in frames:
            ns = codec.stamp_to_ns(frame.stamp)
            if first:
                meta.setdefault('start', frame.stamp)
                bag.write(METADATA_TOPIC, ns, codec.encode_string(json.dumps(meta)))
                if roadmap is not None:
                    msg = codec.map_markers_msg(roadmap, frame.stamp)
                    bag.write(MARKERS_TOPIC, ns, codec.serialize(msg, codec.MARKER_ARRAY))
                first = False
            if last_ns is not None and ns < last_ns:
                raise BagError(f'{path}: frame stamps go backwards ({ns} ns after {last_ns} ns)')
            last_ns = ns
            bag.write(topic, ns, encode_frame(frame, fmt))
            if on_frame is not None:
                on_frame(frame)
        if first:
            raise BagError(f'{path}: no frames to write')
        return dict(bag.counts)


# --------------------------------------------------------------------------- reading

@dataclass
class RawMessage:
    """One stored message: topic, type, log time [ns], CDR bytes and the offered QoS of its connection."""

    topic: str
    msgtype: str
    timestamp: int
    data: bytes
    latched: bool


def _reader(bag: str | Path) -> Reader:
    path = Path(bag)
    if not path.exists():
        raise BagError(f'{path}: bag not found')
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        raise BagError(f'{path}: cannot open as a rosbag2 bag: {exc}') from None
    return reader


def _latched(conn) -> bool:
    profiles = getattr(conn.ext, 'offered_qos_profiles', None) or []
    if isinstance(profiles, str):
        return 'transient_local' in profiles or 'durability: 1' in profiles
    return any(getattr(p, 'durability', None) == QosDurability.TRANSIENT_LOCAL for p in profiles)


def read_raw(bag: str | Path, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
    """Every message of `topics` (all if None) in log-time order, undecoded."""
    reader = _reader(bag)
    try:
        wanted = None if topics is None else set(topics)
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if wanted is not None:
            missing = wanted - {c.topic for c in conns}
            if missing:
                have = ', '.join(sorted(c.topic for c in reader.connections))
                raise BagError(f'{bag}: no topic(s) {", ".join(sorted(missing))} (has {have})')
        for conn, timestamp, data in reader.messages(connections=conns):
            yield RawMessage(conn.topic, conn.msgtype, timestamp, bytes(data), _latched(conn))
    finally:
        reader.close()


def topics(bag: str | Path) -> dict[str, tuple[str, int]]:
    """topic -> (message type, message count)."""
    reader = _reader(bag)
    try:
        return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}
    finally:
        reader.close()


def read_frames(bag: str | Path, topic: str = OBJECTS_TOPIC, *, stats: dict | None = None) -> Iterator[Frame]:
    """Decoded object frames of `topic`, in any object format (FORMATS); `stats` accumulates rejected-row counts."""
    ids = None
    for msg in read_raw(bag, [topic]):
        st: dict = {}
        if msg.msgtype == FORMATS['autoware'] and ids is None:
            from flash_ros.ros import autoware
            ids = autoware.UuidIds(drop_after=float('inf'), embedded_ids=True)
        frame = decode_frame(msg.data, msg.msgtype, stats=st, what=f'{bag}:{topic}@{msg.timestamp}', ids=ids)
        if stats is not None:
            for k, v in st.items():
                stats[k] = stats.get(k, 0) + v
        yield frame


def read_predictions(bag: str | Path, topic: str = PREDICTIONS_TOPIC) -> Iterator[Predictions]:
    """Decoded predictions of `topic` (a recording of the node's ~/output/predictions table or ~/output/objects).

    Autoware's PredictedObjects carry no per-step covariance, so they cannot be evaluated (NLL,
    covariance metrics): BagError, naming the topics to record instead.
    """
    for msg in read_raw(bag, [topic]):
        what = f'{bag}:{topic}@{msg.timestamp}'
        if msg.msgtype == codec.POINTCLOUD2:
            yield codec.decode_predictions(msg.data, what=what)
        elif msg.msgtype == FLASH_PREDICTIONS:
            from flash_ros.ros import typed
            yield typed.decode_predicted_agents(msg.data, what=what)
        elif msg.msgtype == AUTOWARE_PREDICTIONS:
            raise BagError(f'{what}: Autoware PredictedObjects have no per-step covariance and cannot be evaluated; '
                           'record the node\'s ~/output/objects (flash_msgs) or ~/output/predictions instead')
        else:
            raise BagError(f'{what}: {msg.msgtype} is not a prediction type ({codec.POINTCLOUD2}, {FLASH_PREDICTIONS})')


def read_metadata(bag: str | Path, topic: str = METADATA_TOPIC) -> dict:
    """The JSON metadata the converter stored (site, sources, split of each vehicle, ...)."""
    for msg in read_raw(bag, [topic]):
        try:
            return json.loads(codec.decode_string(msg.data))
        except json.JSONDecodeError as exc:
            raise BagError(f'{bag}:{topic}: metadata is not JSON: {exc}') from None
    raise BagError(f'{bag}:{topic}: no metadata message')
