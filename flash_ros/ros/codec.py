"""The one message codec: object and prediction tables <-> sensor_msgs/PointCloud2 CDR (rosbags, ROS 2 Jazzy).

Why PointCloud2: it is a common_interfaces message that carries a typed table (named fields
with offsets and datatypes) as one byte blob, so a whole frame of objects or predictions is
encoded and decoded with one `np.frombuffer` / `tobytes`, no per-row Python, and any ROS tool
(ros2 topic echo, Foxglove, RViz's point display) can still inspect it.

Layout of both tables (see docs/data.md): height 1, width n rows, one PointField per dtype
field (count 1) with the dtype's offset and PointField datatype, point_step = itemsize,
row_step = n * itemsize, little endian, is_dense true, header.stamp = observation time,
header.frame_id = the map frame.

The node, the converter, the replayer and the evaluator all go through this module, so the
wire format has exactly one definition. `decode_*` are defensive (a node must survive any
sender): structural problems raise `CodecError`; compatible field types (float64 x, int32 id,
big endian, padding, extra fields) are converted; rows with non-finite values or repeated ids
are dropped and counted in the optional `stats` dict. A message byte for byte in this module's
own layout (what the node, the converter and the bags send) is read without rosbags' deserializer
(`_own_layout`); anything else takes the generic path.
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

from flash_ros.frame import MAP_FRAME, OBJECT_DTYPE, PREDICTION_DTYPE, Frame, Predictions
from flash_ros.jit import njit
from flash_ros.ros import cdr

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

POINTCLOUD2 = 'sensor_msgs/msg/PointCloud2'
MARKER_ARRAY = 'visualization_msgs/msg/MarkerArray'
STRING = 'std_msgs/msg/String'
CLOCK = 'rosgraph_msgs/msg/Clock'
FLOAT64 = 'std_msgs/msg/Float64'

_T = TYPESTORE.types
PointCloud2 = _T[POINTCLOUD2]
PointField = _T['sensor_msgs/msg/PointField']
Header = _T['std_msgs/msg/Header']
Time = _T['builtin_interfaces/msg/Time']
Duration = _T['builtin_interfaces/msg/Duration']
Marker = _T['visualization_msgs/msg/Marker']
MarkerArray = _T[MARKER_ARRAY]
Point = _T['geometry_msgs/msg/Point']
Pose = _T['geometry_msgs/msg/Pose']
Quaternion = _T['geometry_msgs/msg/Quaternion']
Vector3 = _T['geometry_msgs/msg/Vector3']
ColorRGBA = _T['std_msgs/msg/ColorRGBA']
CompressedImage = _T['sensor_msgs/msg/CompressedImage']
MeshFile = _T['visualization_msgs/msg/MeshFile']
String = _T[STRING]
Clock = _T[CLOCK]

#: PointField datatype codes (sensor_msgs/PointField) <-> numpy base types.
DATATYPES = {1: 'i1', 2: 'u1', 3: 'i2', 4: 'u2', 5: 'i4', 6: 'u4', 7: 'f4', 8: 'f8'}
_CODES = {np.dtype(v).str[1:]: k for k, v in DATATYPES.items()}

#: Object fields a sender must provide; the others take these defaults when absent.
OBJECT_REQUIRED = ('id', 'x', 'y', 'yaw', 'vx', 'vy')
OBJECT_DEFAULTS = {'z': 0.0, 'length': 4.6, 'width': 1.8, 'class': 0}
PREDICTION_REQUIRED = tuple(PREDICTION_DTYPE.names)


class CodecError(ValueError):
    """A message that cannot be read as the expected table (what is wrong and where)."""


# --------------------------------------------------------------------------- time

def stamp_to_ns(stamp: float) -> int:
    """Seconds -> integer nanoseconds, rounded to the microsecond (float64 epoch seconds hold no more)."""
    return int(round(stamp * 1e6)) * 1000


def time_msg(stamp: float):
    ns = stamp_to_ns(stamp)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def ns_to_stamp(sec: int, nanosec: int) -> float:
    return sec + nanosec * 1e-9


def header(stamp: float, frame_id: str = MAP_FRAME):
    return Header(stamp=time_msg(stamp), frame_id=frame_id)


# --------------------------------------------------------------------------- tables

def table_msg(table: np.ndarray, stamp: float, frame_id: str = MAP_FRAME):
    """A structured array as a PointCloud2 message object (for rosbags writers)."""
    dt = table.dtype
    fields = []
    for name in dt.names:
        base, offset = dt.fields[name][:2]
        code = _CODES.get(base.str[1:])
        if code is None or base.shape:
            raise CodecError(f'field {name!r}: dtype {base} has no PointField datatype')
        fields.append(PointField(name=name, offset=offset, datatype=code, count=1))
    le = np.ascontiguousarray(table, dtype=dt.newbyteorder('<'))
    data = np.frombuffer(le.tobytes(), dtype=np.uint8)
    return PointCloud2(header=header(stamp, frame_id), height=1, width=len(table), fields=fields,
                       is_bigendian=False, point_step=dt.itemsize, row_step=dt.itemsize * len(table),
                       data=data, is_dense=True)


@functools.lru_cache(maxsize=16)
def _prefix(dt: np.dtype, frame_id: str) -> tuple[np.ndarray, int]:
    """A table's PointCloud2 record up to the data count, all constant fields set; the bytes that end it.

    The layout comes from the message definition (flash_ros.ros.cdr); computed once per
    (dtype, frame_id): encoding a frame is then a copy of this small record, three counts and
    one join with the table's bytes, instead of rosbags' generic per-field serializer (about
    0.25 ms a frame). The bytes are those of rosbags' serializer (checked by the tests).
    """
    names = list(dt.names)
    lengths = {'header.frame_id': len(frame_id.encode()), 'fields': len(names),
               'fields.name': [len(n.encode()) for n in names], 'data': 0}
    layout = cdr.record_dtype(TYPESTORE, POINTCLOUD2, lengths=lengths)
    rec = np.zeros(1, layout)
    cdr.fill_counts(rec)
    rec['header']['frame_id'] = frame_id.encode()
    rec['height'], rec['is_bigendian'], rec['point_step'] = 1, False, dt.itemsize
    for i, name in enumerate(names):
        base, offset = dt.fields[name][:2]
        code = _CODES.get(base.str[1:])
        if code is None or base.shape:
            raise CodecError(f'field {name!r}: dtype {base} has no PointField datatype')
        f = rec[f'fields[{i}]']
        f['name'], f['offset'], f['datatype'], f['count'] = name.encode(), offset, code, 1
    return rec, cdr.offset_of(layout, '#data') + 4


@functools.lru_cache(maxsize=8)
def _suffix(phase: int) -> bytes:
    """The PointCloud2 bytes after the data (is_dense true), the data ending `phase` bytes past an 8-aligned offset."""
    after = cdr.record_dtype(TYPESTORE, POINTCLOUD2, lengths={'header.frame_id': 0, 'fields': 0, 'data': 0})
    start = cdr.offset_of(after, '#data') + 4
    shift = (phase - start) % 8  # data bytes that put the end of the data at `phase`
    layout = cdr.record_dtype(TYPESTORE, POINTCLOUD2, lengths={'header.frame_id': 0, 'fields': 0, 'data': shift})
    rec = np.zeros(1, layout)
    rec['is_dense'] = True
    return rec.tobytes()[start + shift:]


@functools.lru_cache(maxsize=1)
def header_stamp_offset() -> int:
    """Byte offset of header.stamp in a message that starts with a std_msgs/Header (after the encapsulation)."""
    return 4 + cdr.offset_of(cdr.record_dtype(TYPESTORE, 'std_msgs/msg/Header', lengths={'frame_id': 0}), 'stamp')


@functools.lru_cache(maxsize=1)
def header_frame_id_offset() -> int:
    """Byte offset of header.frame_id's length in a message that starts with a std_msgs/Header (after the
    encapsulation); the string's bytes follow it."""
    return 4 + cdr.offset_of(cdr.record_dtype(TYPESTORE, 'std_msgs/msg/Header', lengths={'frame_id': 0}), '#frame_id')


def encode_table(table: np.ndarray, stamp: float, frame_id: str = MAP_FRAME,
                 header_stamp: tuple[int, int] | None = None) -> bytes:
    """CDR bytes of `table_msg(table, stamp, frame_id)`, built directly (vectorised data, cached field list).

    `header_stamp` = (sec, nanosec), if given, is written as the header stamp instead of
    `stamp` (the node copies its input's stamp byte-exact: a float cannot hold it). The
    table's bytes are copied once, straight into the result (`bytes.join` of a memoryview),
    which matters for a 1.2 MB prediction table.
    """
    dt = table.dtype
    if dt.isnative is False or any(dt.fields[n][0].byteorder == '>' for n in dt.names):
        raw = serialize(table_msg(table, stamp, frame_id), POINTCLOUD2)
        if header_stamp is not None:
            raw = bytearray(raw)
            struct.pack_into('<iI', raw, header_stamp_offset(), *header_stamp)
            raw = bytes(raw)
        return raw
    template, cut = _prefix(dt, frame_id)
    if header_stamp is None:
        ns = stamp_to_ns(stamp)
        header_stamp = (ns // 1_000_000_000, ns % 1_000_000_000)
    n = len(table)
    size = dt.itemsize * n
    head = bytearray(template.tobytes())  # not template.copy(): numpy need not copy the padding bytes
    rec = np.frombuffer(head, template.dtype, count=1)
    rec['header']['stamp']['sec'], rec['header']['stamp']['nanosec'] = header_stamp
    rec['width'], rec['row_step'], rec['#data'] = n, size, size
    data = memoryview(np.ascontiguousarray(table)).cast('B') if n else b''
    return b''.join((cdr.ENCAPSULATION, memoryview(head)[:cut], data, _suffix((cut + size) % 8)))


def _view(msg, what: str) -> tuple[np.ndarray, dict[str, Any]]:
    """Structured view of a PointCloud2's data with its declared fields; checks the structure."""
    fields = {}
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    for f in msg.fields:
        if f.datatype not in DATATYPES:
            raise CodecError(f'{what}: field {f.name!r} has unknown PointField datatype {f.datatype}')
        if f.count != 1:
            raise CodecError(f'{what}: field {f.name!r} has count {f.count}, expected 1')
        base = np.dtype(DATATYPES[f.datatype]).newbyteorder('>' if msg.is_bigendian else '<')
        if f.offset + base.itemsize > step:
            raise CodecError(f'{what}: field {f.name!r} (offset {f.offset}, {base.itemsize} bytes) '
                             f'does not fit in point_step {step}')
        if f.name in fields:
            raise CodecError(f'{what}: field {f.name!r} is declared twice')
        fields[f.name] = (base, int(f.offset))
    data = np.asarray(msg.data, dtype=np.uint8)
    if n and step == 0:
        raise CodecError(f'{what}: point_step is 0 for {n} points')
    if int(msg.row_step) != step * int(msg.width):
        raise CodecError(f'{what}: row_step {msg.row_step} != point_step {step} * width {msg.width}')
    if data.size != n * step:
        raise CodecError(f'{what}: data has {data.size} bytes, expected {n} points * {step} = {n * step}')
    if not fields:
        raise CodecError(f'{what}: no fields')
    dt = np.dtype({'names': list(fields), 'formats': [b for b, _ in fields.values()],
                   'offsets': [o for _, o in fields.values()], 'itemsize': max(step, 1)})
    view = np.frombuffer(data.tobytes() if n else b'', dtype=dt, count=n)
    return view, {'stamp': ns_to_stamp(msg.header.stamp.sec, msg.header.stamp.nanosec),
                  'frame_id': msg.header.frame_id}


def _convert(view: np.ndarray, target: np.dtype, required: tuple[str, ...], defaults: dict[str, Any],
             what: str) -> np.ndarray:
    names = view.dtype.names or ()
    missing = [r for r in required if r not in names]
    if missing:
        raise CodecError(f'{what}: missing required field(s) {", ".join(missing)} (has {", ".join(names)})')
    if view.dtype == target:  # our own layout (same names, types, offsets, itemsize): one copy
        return view.copy()
    out = np.zeros(view.size, target)
    for name in target.names:
        want = target.fields[name][0]
        if name in names:
            src = view[name]
            if want.kind in 'ui' and src.dtype.kind == 'f':
                raise CodecError(f'{what}: field {name!r} must be an integer type, got {src.dtype.name}')
            if want.kind == 'f' and src.dtype.itemsize > want.itemsize:
                # a float64 beyond float32's range becomes inf here and is then dropped (counted) by _clean
                with np.errstate(over='ignore', invalid='ignore'):
                    out[name] = src
            else:
                out[name] = src  # numpy casts (byte order, width); negative ids are dropped by _clean
        else:
            out[name] = defaults.get(name, 0)
    return out


@functools.lru_cache(maxsize=8)
def _float_fields(dt: np.dtype) -> tuple[str, ...]:
    return tuple(n for n in dt.names if dt.fields[n][0].kind == 'f')


@njit
def _objects_clean(rows) -> bool:
    """Every OBJECT_DTYPE row has finite floats and its own id (`_clean`'s checks of an object table in one pass:
    v - v is 0 for a finite v, else NaN)."""
    n = rows.size
    ids = np.empty(n, np.uint32)
    for i in range(n):
        r = rows[i]
        small = (r.z - r.z) + (r.yaw - r.yaw) + (r.vx - r.vx) + (r.vy - r.vy) + (r.length - r.length) + \
            (r.width - r.width)
        if (r.x - r.x) + (r.y - r.y) + np.float64(small) != 0.0:
            return False
        ids[i] = r.id
    ids.sort()
    for i in range(1, n):
        if ids[i] == ids[i - 1]:
            return False
    return True


def warm_kernels() -> None:
    """Compile or load `_objects_clean` for the decoder's rows (`make build`; the node's `warm_io` decodes too)."""
    _objects_clean(np.zeros(2, OBJECT_DTYPE))


def _clean(view: np.ndarray, out: np.ndarray, key: str | None, stats: dict | None) -> np.ndarray:
    """Drop rows with non-finite floats, negative integer ids, or (if `key`) repeated keys (keep the first).

    Finiteness is checked after the conversion to float32, so a float64 beyond float32's range
    (which would become inf) is rejected too. An object table (OBJECT_DTYPE, unsigned ids) is first checked
    in one compiled pass (`_objects_clean`): a clean one is returned as it is, without numpy's dozen calls.
    """
    n = out.size
    if key == 'id' and out.dtype == OBJECT_DTYPE and view.dtype[key].kind == 'u' and _objects_clean(out):
        if stats is not None:
            stats.update(received=int(n), nonfinite=0, bad_id=0, duplicates=0, rejected=0)
        return out
    ok = np.ones(n, bool)
    for name in _float_fields(out.dtype):
        ok &= np.isfinite(out[name])
    n_nonfinite = n - int(np.count_nonzero(ok))
    n_bad_id = 0
    if key is not None and view[key].dtype.kind == 'i':
        bad_id = view[key] < 0
        n_bad_id = int(np.count_nonzero(bad_id))
        if n_bad_id:
            ok &= ~bad_id
    n_dup = 0
    if key is not None:
        ids = out[key] if n_nonfinite + n_bad_id == 0 else out[key][ok]
        sorted_ids = np.sort(ids)
        if sorted_ids.size > 1 and bool(np.any(sorted_ids[1:] == sorted_ids[:-1])):
            idx = np.flatnonzero(ok)
            _, first = np.unique(ids, return_index=True)
            keep = np.zeros(idx.size, bool)
            keep[first] = True
            n_dup = int(idx.size - first.size)
            ok[idx[~keep]] = False
    rejected = n - int(np.count_nonzero(ok))
    if stats is not None:
        stats.update(received=int(n), nonfinite=n_nonfinite, bad_id=n_bad_id, duplicates=n_dup, rejected=rejected)
    return out if rejected == 0 else out[ok]


def deserialize(data: bytes | memoryview, msgtype: str, what: str = 'message'):
    try:
        return TYPESTORE.deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises several types for malformed CDR
        raise CodecError(f'{what}: not a valid {msgtype} CDR message: {exc}') from None


def serialize(msg, msgtype: str) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


# --------------------------------------------------------------------------- objects

def objects_msg(frame: Frame):
    """Frame -> PointCloud2 message object (OBJECT_DTYPE table)."""
    return table_msg(np.asarray(frame.objects, dtype=OBJECT_DTYPE), frame.stamp, frame.frame_id)


def encode_objects(frame: Frame) -> bytes:
    """Frame -> CDR bytes of a PointCloud2 object table."""
    return encode_table(np.asarray(frame.objects, dtype=OBJECT_DTYPE), frame.stamp, frame.frame_id)


@functools.lru_cache(maxsize=16)
def _own_prefix(dt: np.dtype, frame_id: str) -> tuple[bytes, int, tuple[tuple[int, int], ...], dict[str, int]]:
    """`_prefix`'s record as bytes, its length, the byte ranges that are the same in every message of (dt,
    frame_id), and the offsets of the ones that are not (stamp, width, row_step, data count)."""
    template, cut = _prefix(dt, frame_id)
    rec = template.dtype
    at = {'stamp': cdr.offset_of(rec, 'header.stamp'), 'width': cdr.offset_of(rec, 'width'),
          'row_step': cdr.offset_of(rec, 'row_step'), 'count': cdr.offset_of(rec, '#data')}
    variable = sorted([(at['stamp'], at['stamp'] + 8)] + [(at[k], at[k] + 4) for k in ('width', 'row_step', 'count')])
    fixed, pos = [], 0
    for start, end in variable:
        if start > pos:
            fixed.append((pos, start))
        pos = end
    return template.tobytes()[:cut], cut, tuple(fixed), at


def _own_layout(data: bytes | memoryview, dt: np.dtype) -> tuple[np.ndarray, dict[str, Any]] | None:
    """(rows copied out, header) of a PointCloud2 byte for byte in `encode_table`'s layout of `dt` (what the
    node, the converter and the bags send); None for any other message, which the generic path then decodes or
    rejects, naming the problem. Reads the frame id, compares the bytes every such message shares
    (`_own_prefix`), the counts, the suffix and the length: rosbags' deserializer, the field list and the
    conversion are skipped (about 0.05 of the 0.10 ms of a 150-object frame, and more in a node that idled
    before it)."""
    raw = memoryview(data).cast('B')
    total, at_id = len(raw), header_frame_id_offset()
    if total < at_id + 4 or raw[:2] != cdr.ENCAPSULATION[:2]:  # little-endian CDR (options may count DDS padding)
        return None
    (n_chars,) = struct.unpack_from('<I', raw, at_id)  # header.frame_id's length, NUL included
    if not 0 < n_chars <= total - at_id - 4:
        return None
    try:
        frame_id = bytes(raw[at_id + 4:at_id + 3 + n_chars]).decode()
    except UnicodeDecodeError:
        return None
    head, cut, fixed, at = _own_prefix(dt, frame_id)
    body = raw[4:]
    if total < 4 + cut or any(body[a:b] != head[a:b] for a, b in fixed):
        return None
    sec, nanosec = struct.unpack_from('<iI', body, at['stamp'])
    (n,), (row_step,), (size,) = (struct.unpack_from('<I', body, at[k]) for k in ('width', 'row_step', 'count'))
    suffix = _suffix((cut + size) % 8)
    end = 4 + cut + size + len(suffix)
    if (size != n * dt.itemsize or row_step != size or raw[end - len(suffix):end] != suffix
            or not 0 <= total - end <= 3 or any(raw[end:])):
        return None  # (up to 3 zero bytes may follow: DDS pads a payload to a multiple of 4)
    rows = np.frombuffer(raw, dt, count=n, offset=4 + cut).copy()
    return rows, {'stamp': ns_to_stamp(sec, nanosec), 'frame_id': frame_id}


def decode_objects_msg(msg, *, stats: dict | None = None, what: str = 'objects') -> Frame:
    """PointCloud2 message object -> Frame; see `decode_objects`."""
    view, head = _view(msg, what)
    out = _convert(view, OBJECT_DTYPE, OBJECT_REQUIRED, OBJECT_DEFAULTS, what)
    out = _clean(view, out, 'id', stats)
    return Frame(stamp=head['stamp'], objects=out, frame_id=head['frame_id'])


def decode_objects(data: bytes | memoryview, *, stats: dict | None = None, what: str = 'objects') -> Frame:
    """CDR bytes -> Frame (OBJECT_DTYPE rows in the sender's order).

    Raises CodecError for bytes that are not a PointCloud2, missing required fields
    (OBJECT_REQUIRED), unknown or float-for-integer datatypes, or a point_step / row_step /
    data length that disagree. Converts compatible types. Drops rows with any non-finite
    float, a negative id, or an id already seen in the message (the first is kept); if
    `stats` is a dict it receives received / nonfinite / bad_id / duplicates / rejected counts.
    """
    own = _own_layout(data, OBJECT_DTYPE)
    if own is None:
        return decode_objects_msg(deserialize(data, POINTCLOUD2, what), stats=stats, what=what)
    rows, head = own
    return Frame(stamp=head['stamp'], objects=_clean(rows, rows, 'id', stats), frame_id=head['frame_id'])


# --------------------------------------------------------------------------- predictions

def predictions_msg(pred: Predictions):
    return table_msg(np.asarray(pred.table, dtype=PREDICTION_DTYPE), pred.stamp, pred.frame_id)


def encode_predictions(pred: Predictions, header_stamp: tuple[int, int] | None = None) -> bytes:
    """Predictions -> CDR bytes of a PointCloud2 prediction table (rows as given: (id, goal, t)).

    `header_stamp` = (sec, nanosec) replaces `pred.stamp` in the header (see `encode_table`).
    """
    return encode_table(np.asarray(pred.table, dtype=PREDICTION_DTYPE), pred.stamp, pred.frame_id,
                        header_stamp=header_stamp)


def decode_predictions_msg(msg, *, stats: dict | None = None, what: str = 'predictions') -> Predictions:
    view, head = _view(msg, what)
    out = _convert(view, PREDICTION_DTYPE, PREDICTION_REQUIRED, {}, what)
    out = _clean(view, out, None, stats)
    return Predictions(stamp=head['stamp'], table=out, frame_id=head['frame_id'])


def decode_predictions(data: bytes | memoryview, *, stats: dict | None = None,
                       what: str = 'predictions') -> Predictions:
    """CDR bytes -> Predictions; every PREDICTION_DTYPE field is required; non-finite rows dropped."""
    return decode_predictions_msg(deserialize(data, POINTCLOUD2, what), stats=stats, what=what)


# --------------------------------------------------------------------------- markers

_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
LINE_STRIP = 4


def _marker(stamp: float, frame_id: str, ns: str, mid: int, xy: np.ndarray, color, width: float,
            lifetime: float = 0.0, action: int = 0):
    pts = [Point(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(xy, dtype=np.float64)]
    life_ns = stamp_to_ns(lifetime)
    return Marker(
        header=header(stamp, frame_id), ns=ns, id=int(mid), type=LINE_STRIP, action=action,
        pose=Pose(position=Point(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY),
        scale=Vector3(x=float(width), y=0.0, z=0.0), color=ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3]),
        lifetime=Duration(sec=life_ns // 1_000_000_000, nanosec=life_ns % 1_000_000_000), frame_locked=False,
        points=pts, colors=[], texture_resource='',
        texture=CompressedImage(header=header(0.0, ''), format='', data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text='', mesh_resource='',
        mesh_file=MeshFile(filename='', data=np.zeros(0, np.uint8)), mesh_use_embedded_materials=False)


def encode_markers(pred: Predictions, ns: str | None = None, lifetime: float | None = None) -> bytes:
    """Predictions -> CDR bytes of a visualization_msgs/MarkerArray (RViz, Foxglove).

    Delegates to `flash_ros.ros.markers` (the NODE engineer's vectorised CDR writer), so there is
    one picture of a prediction; `ns` / `lifetime` are accepted for the ARCHITECTURE signature
    and ignored (the namespaces and the DELETEALL-per-message scheme are fixed there).
    """
    from flash_ros.ros.markers import encode_markers as _encode

    return _encode(pred)


def map_markers_msg(roadmap, stamp: float = 0.0, frame_id: str = MAP_FRAME, ns: str = 'lanes'):
    """Lane centre lines of a RoadMap as a MarkerArray (one LINE_STRIP per lane, id = lane index)."""
    markers = []
    for lane in roadmap.lanes:
        colour = (0.6, 0.6, 0.6, 1.0) if getattr(lane, 'type', 'driving') == 'driving' else (0.3, 0.5, 0.9, 1.0)
        markers.append(_marker(stamp, frame_id, ns, int(lane.index), np.asarray(lane.centre)[:, :2], colour, 0.15))
    return MarkerArray(markers=markers)


# --------------------------------------------------------------------------- small messages

def encode_string(text: str) -> bytes:
    return serialize(String(data=text), STRING)


def decode_string(data: bytes | memoryview) -> str:
    return deserialize(data, STRING, 'string').data


def clock_msg(stamp: float):
    return Clock(clock=time_msg(stamp))


def encode_clock(stamp: float) -> bytes:
    return serialize(clock_msg(stamp), CLOCK)


