"""Autoware interop: autoware_perception_msgs/TrackedObjects in, PredictedObjects out, as pure conversions.

Layouts and constants come from Autoware's own package (autoware_perception_msgs, built from
its upstream sources): rosbags registers its installed .msg files (flash_ros.ros.interfaces) to
read TrackedObjects, and the CDR writers below lay their bytes out with flash_ros.ros.cdr from
the same definitions. Labels, shape types and orientation availabilities are the package's
constants (`constant('CAR')`, or `autoware.CAR` as a module attribute), read on first use.

Conversions (each a pure function of arrays, vectorised):
- `UuidIds`: UUID -> stable uint32 id; an id is forgotten `drop_after` seconds after its UUID
  was last seen (as the predictor forgets the agent), ids are never reused while remembered.
- `quaternion_yaw` + `heading`: yaw of the pose's quaternion; with orientation UNAVAILABLE the
  heading of the map-frame velocity (the yaw if slower than MIN_HEADING_SPEED), with
  SIGN_UNKNOWN the yaw turned by pi when it points against the velocity.
- `twist_to_map`: object-frame twist (Autoware's convention: the twist is in the object's own
  frame) -> map-frame vx, vy.
- `shape_size`: bounding box -> (dimensions.x, dimensions.y); cylinder -> diameter for both;
  polygon -> extent of the footprint; unusable sizes -> the codec's defaults.
- `classify`: most probable label; CAR -> car, TRUCK / BUS / TRAILER -> truck,
  MOTORCYCLE / BICYCLE -> motorcycle; every other label of the package (PEDESTRIAN, UNKNOWN,
  ANIMAL, HAZARD, ...) is not predicted (counted).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache, lru_cache
from operator import attrgetter

import numpy as np

from flash_ros.frame import OBJECT_DTYPE, Frame, ObjectClass, Predictions
from flash_ros.jit import njit
from flash_ros.ros import cdr
from flash_ros.ros.codec import OBJECT_DEFAULTS, CodecError, ns_to_stamp

PKG = 'autoware_perception_msgs'
TRACKED_OBJECTS = f'{PKG}/msg/TrackedObjects'
TRACKED_OBJECT = f'{PKG}/msg/TrackedObject'
PREDICTED_OBJECTS = f'{PKG}/msg/PredictedObjects'
PREDICTED_OBJECT = f'{PKG}/msg/PredictedObject'
#: Which message of the package defines each constant flash_ros uses.
CONSTANT_OWNERS = {**dict.fromkeys(('UNKNOWN', 'CAR', 'TRUCK', 'BUS', 'TRAILER', 'MOTORCYCLE', 'BICYCLE',
                                    'PEDESTRIAN', 'ANIMAL', 'HAZARD', 'OVER_DRIVABLE', 'UNDER_DRIVABLE'),
                                   'ObjectClassification'),
                   **dict.fromkeys(('BOUNDING_BOX', 'CYLINDER', 'POLYGON'), 'Shape'),
                   **dict.fromkeys(('UNAVAILABLE', 'SIGN_UNKNOWN', 'AVAILABLE'), 'TrackedObjectKinematics')}
#: Predicted Autoware labels (by the package's constant names) -> ObjectClass; every other label is not predicted.
PREDICTED_LABELS = {'CAR': ObjectClass.CAR, 'TRUCK': ObjectClass.TRUCK, 'BUS': ObjectClass.TRUCK,
                    'TRAILER': ObjectClass.TRUCK, 'MOTORCYCLE': ObjectClass.MOTORCYCLE,
                    'BICYCLE': ObjectClass.MOTORCYCLE}
#: ObjectClass -> Autoware label name (for the output of a table or flash input).
CLASS_LABEL_NAMES = {ObjectClass.UNKNOWN: 'UNKNOWN', ObjectClass.CAR: 'CAR', ObjectClass.TRUCK: 'TRUCK',
                     ObjectClass.MOTORCYCLE: 'MOTORCYCLE'}
#: Below this speed [m/s] the velocity's direction is noise (as motion/history.py).
MIN_HEADING_SPEED = 0.5
#: Height written for objects without one (NGSIM has none) [m].
DEFAULT_HEIGHT = 1.5


def register(typestore) -> None:
    """Add Autoware's types to a rosbags typestore, from the installed package's .msg files (idempotent)."""
    from flash_ros.ros import interfaces

    interfaces.register(typestore, PKG)


def typestore():
    """The codec's typestore with Autoware's types registered."""
    from flash_ros.ros import codec

    register(codec.TYPESTORE)
    return codec.TYPESTORE


@cache
def constant(name: str) -> int:
    """A constant of the package (label, shape type, orientation availability), from its .msg files."""
    owner = CONSTANT_OWNERS.get(name)
    if owner is None:
        raise KeyError(f'{name}: not a constant flash_ros reads from {PKG}')
    return int(getattr(typestore().types[f'{PKG}/msg/{owner}'], name))


def __getattr__(name: str) -> int:
    if name in CONSTANT_OWNERS:
        return constant(name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


@lru_cache(maxsize=1)
def label_classes() -> np.ndarray:
    """Autoware label -> ObjectClass code (-1 = not predicted), over every label the package defines."""
    labels = {n: constant(n) for n, owner in CONSTANT_OWNERS.items() if owner == 'ObjectClassification'}
    out = np.full(max(labels.values()) + 1, -1, np.int16)
    for name, cls in PREDICTED_LABELS.items():
        out[labels[name]] = cls
    return out


def class_label(cls_code: int) -> int:
    """The Autoware label of an ObjectClass code."""
    return constant(CLASS_LABEL_NAMES.get(ObjectClass(cls_code), 'UNKNOWN'))


# --------------------------------------------------------------------------- pure conversions

def quaternion_yaw(qx, qy, qz, qw) -> np.ndarray:
    """Yaw [rad] of quaternions (rotation about z; ZYX convention), vectorised."""
    qx, qy, qz, qw = (np.asarray(v, dtype=np.float64) for v in (qx, qy, qz, qw))
    return np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def twist_to_map(vx_obj, vy_obj, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame linear twist -> map-frame (vx, vy), rotating by the object's yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    vx_obj, vy_obj = np.asarray(vx_obj, np.float64), np.asarray(vy_obj, np.float64)
    return c * vx_obj - s * vy_obj, s * vx_obj + c * vy_obj


def heading(yaw, vx, vy, availability) -> np.ndarray:
    """The object's heading given Autoware's orientation_availability (see the module docstring)."""
    yaw = np.asarray(yaw, np.float64)
    vx, vy = np.asarray(vx, np.float64), np.asarray(vy, np.float64)
    avail = np.asarray(availability)
    moving = np.hypot(vx, vy) >= MIN_HEADING_SPEED
    course = np.arctan2(vy, vx)
    out = np.where((avail == constant('UNAVAILABLE')) & moving, course, yaw)
    against = (avail == constant('SIGN_UNKNOWN')) & moving & (np.cos(yaw - course) < 0.0)
    out = np.where(against, yaw + np.pi, out)
    return np.arctan2(np.sin(out), np.cos(out))


def shape_size(shape_type, dims_x, dims_y, footprint_extent) -> tuple[np.ndarray, np.ndarray]:
    """(length, width) [m] from Autoware shapes; footprint_extent = (n, 2) x / y extent of each polygon."""
    t = np.asarray(shape_type)
    dx, dy = np.asarray(dims_x, np.float64), np.asarray(dims_y, np.float64)
    ext = np.asarray(footprint_extent, np.float64).reshape(-1, 2)
    polygon, cylinder = t == constant('POLYGON'), t == constant('CYLINDER')
    length = np.where(polygon, ext[:, 0], dx)
    width = np.where(polygon, ext[:, 1], np.where(cylinder, dx, dy))
    good = np.isfinite(length) & np.isfinite(width) & (length > 0) & (width > 0)
    return (np.where(good, length, OBJECT_DEFAULTS['length']), np.where(good, width, OBJECT_DEFAULTS['width']))


def classify(labels: np.ndarray) -> np.ndarray:
    """Autoware labels (the most probable of each object) -> ObjectClass codes; -1 = not predicted."""
    lab = np.asarray(labels, dtype=np.int64)
    out = np.full(lab.shape, -1, np.int16)
    table = label_classes()
    ok = (lab >= 0) & (lab < table.size)
    out[ok] = table[lab[ok]]
    return out


_ZERO12, _ZERO4 = bytes(12), bytes(4)


@dataclass
class UuidIds:
    """UUID (16 bytes) -> stable uint32 id; forgotten `drop_after` s after the UUID was last seen."""

    drop_after: float
    #: True: a UUID that is a little-endian uint32 followed by 12 zero bytes (what `uuid` and the bag
    #: writer make of an id) is read back as that id (bags written by ngsim_to_bag --format autoware)
    embedded_ids: bool = False
    ids: dict[bytes, int] = field(default_factory=dict)
    seen: dict[bytes, float] = field(default_factory=dict)
    uuids: dict[int, bytes] = field(default_factory=dict)
    next_id: int = 1

    def assign(self, uuids: list[bytes], stamp: float) -> np.ndarray:
        """Ids of `uuids` at `stamp` (new UUIDs get new ids); evicts the UUIDs unseen for longer than drop_after."""
        stale = [u for u, t in self.seen.items() if stamp - t > self.drop_after + 1e-9 or t > stamp]
        for u in stale:
            self.uuids.pop(self.ids.pop(u), None)
            del self.seen[u]
        out = np.empty(len(uuids), np.uint32)
        for i, u in enumerate(uuids):
            key = self.ids.get(u)
            if key is None and self.embedded_ids and u[4:] == _ZERO12 and u[:4] != _ZERO4:
                key = self.ids[u] = int.from_bytes(u[:4], 'little')
                self.uuids[key] = u
            if key is None:
                while self.next_id in self.uuids or self.next_id == 0:
                    self.next_id = (self.next_id + 1) & 0xFFFFFFFF
                key = self.ids[u] = self.next_id
                self.uuids[key] = u
                self.next_id = (self.next_id + 1) & 0xFFFFFFFF
            self.seen[u] = stamp
            out[i] = key
        return out

    def uuid(self, object_id: int) -> bytes:
        """The UUID of an id (for the output): `uuid_rows` of one id."""
        return self.uuid_rows([object_id])[0].tobytes()

    def uuid_rows(self, object_ids: np.ndarray) -> np.ndarray:
        """The UUID of each id (for the output), as (n, 16) uint8 rows; an id not from a UUID gets its little-endian
        bytes, zero padded."""
        keys = np.asarray(object_ids, np.uint32)
        out = np.zeros((keys.size, 16), np.uint8)
        out[:, :4] = keys.astype('<u4').view(np.uint8).reshape(-1, 4)
        known = [self.uuids.get(key) for key in keys.tolist()]
        at = [i for i, u in enumerate(known) if u is not None]
        if at:
            out[at] = np.frombuffer(b''.join([known[i] for i in at]), np.uint8).reshape(-1, 16)
        return out


# --------------------------------------------------------------------------- TrackedObjects -> Frame

def _empty(*shape, dtype=np.float64):
    return field(default_factory=lambda: np.zeros(shape, dtype))


@dataclass
class Extras:
    """What PredictedObjects copies back of the kept objects of the last TrackedObjects: one row per object, in
    ascending id (`ids`); classifications and footprint points padded, with their counts per row."""

    ids: np.ndarray = _empty(0, dtype=np.uint32)
    existence: np.ndarray = _empty(0)
    classes: np.ndarray = _empty(0, 0, 2)  # (label, probability) pairs
    n_cls: np.ndarray = _empty(0, dtype=np.int64)
    shape_type: np.ndarray = _empty(0, dtype=np.uint8)
    footprint: np.ndarray = _empty(0, 0, 3, dtype=np.float32)  # points (x, y, z)
    n_points: np.ndarray = _empty(0, dtype=np.int64)
    dims: np.ndarray = _empty(0, 3)
    pose_cov: np.ndarray = _empty(0, 36)
    twist: np.ndarray = _empty(0, 42)  # linear, angular, then the 36 covariances
    accel: np.ndarray = _empty(0, 42)

    def __len__(self) -> int:
        return int(self.ids.size)

    def rows_of(self, object_ids: np.ndarray) -> np.ndarray:
        """The row of each id, -1 for an id without extras."""
        object_ids = np.asarray(object_ids, np.uint32)
        at = np.searchsorted(self.ids, object_ids)
        found = at < self.ids.size
        found[found] = self.ids[at[found]] == object_ids[found]
        return np.where(found, at, -1)


def _rows(n, pos, q, tw, avail, labels, stype, dims, ext, all_ids, stats):
    """(OBJECT_DTYPE rows of the predictable objects, which of the n objects they are, every object's id) from
    the per-object arrays of a TrackedObjects (both decoders: `tracked_to_frame`, `_tracked_fast`)."""
    cls_code = classify(labels)
    yaw_q = quaternion_yaw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    vx, vy = twist_to_map(tw[:, 0], tw[:, 1], yaw_q)
    yaw = heading(yaw_q, vx, vy, avail)
    length, width = shape_size(stype, dims[:, 0], dims[:, 1], ext)
    full = np.zeros(n, OBJECT_DTYPE)
    full['id'] = all_ids
    full['x'], full['y'] = pos[:, 0], pos[:, 1]
    full['z'] = np.where(np.isfinite(pos[:, 2]), pos[:, 2], 0.0)  # a height is not needed to predict
    full['yaw'], full['vx'], full['vy'] = yaw, vx, vy
    full['length'], full['width'] = length, width
    full['class'] = np.maximum(cls_code, 0)
    finite = np.ones(n, bool)
    for name in ('x', 'y', 'yaw', 'vx', 'vy', 'length', 'width'):  # after the cast: 1e39 is inf in float32
        finite &= np.isfinite(full[name])
    keep = (cls_code >= 0) & finite
    _, first = np.unique(all_ids, return_index=True)
    unique = np.zeros(n, bool)
    unique[first] = True  # a UUID repeated in the message: the first object is kept
    duplicates = keep & ~unique
    keep &= unique
    out = full[keep]
    if stats is not None:
        not_predicted = int(np.count_nonzero(cls_code < 0))
        nonfinite = int(np.count_nonzero((cls_code >= 0) & ~finite))
        stats.update(received=n, not_predicted=not_predicted, nonfinite=nonfinite,
                     duplicates=int(np.count_nonzero(duplicates)), rejected=n - int(keep.sum()))
    return out, keep, all_ids


def tracked_to_frame(msg, ids: UuidIds, *, stats: dict | None = None, extras: Extras | None = None) -> Frame:
    """A deserialized TrackedObjects (rosbags or rclpy object) -> Frame of the predictable objects.

    stats receives received / not_predicted (pedestrians, unknowns) / nonfinite / duplicates (a UUID
    repeated in the message; the first is kept) / rejected counts.
    """
    stamp = ns_to_stamp(msg.header.stamp.sec, msg.header.stamp.nanosec)
    objs = list(msg.objects)
    n = len(objs)
    classes = [[(int(c.label), float(c.probability)) for c in o.classification] for o in objs]
    # the most probable label (Python's max: the first of equals, NaN as it compares)
    labels = np.array([max(cls, key=lambda c: c[1])[0] if cls else constant('UNKNOWN') for cls in classes],
                      np.int64)
    footprints = [np.array([[pt.x, pt.y, pt.z] for pt in o.shape.footprint.points], np.float32).reshape(-1, 3)
                  for o in objs]
    n_cls = np.array([len(c) for c in classes], np.int64)
    n_points = np.array([len(f) for f in footprints], np.int64)
    cls = np.zeros((n, int(n_cls.max(initial=0)), 2))
    fp = np.zeros((n, int(n_points.max(initial=0)), 3), np.float32)
    for i in range(n):
        cls[i, :n_cls[i]] = np.reshape(classes[i], (-1, 2))
        fp[i, :n_points[i]] = footprints[i]
    ext = np.zeros((n, 2))
    for i, o in enumerate(objs):
        if o.shape.type == constant('POLYGON') and len(o.shape.footprint.points):
            fx = [pt.x for pt in o.shape.footprint.points]
            fy = [pt.y for pt in o.shape.footprint.points]
            ext[i] = (max(fx) - min(fx), max(fy) - min(fy))
    uuids = [bytes(bytearray(o.object_id.uuid)) for o in objs]
    for i, u in enumerate(uuids):
        if len(u) != 16:
            raise CodecError(f'TrackedObjects: object {i} has a UUID of {len(u)} bytes, expected 16')

    def get(path: str) -> np.ndarray:
        read = attrgetter(path)
        return np.array([read(o) for o in objs], np.float64)

    return _objects_frame(get, n, stamp, msg.header.frame_id, uuids, labels, ext, (cls, n_cls), (fp, n_points), ids,
                          stats, extras)


def _objects_frame(get, n: int, stamp: float, frame_id: str, uuids: list[bytes], labels: np.ndarray,
                   ext: np.ndarray, classes: tuple, footprints: tuple, ids: UuidIds, stats: dict | None,
                   extras: Extras | None) -> Frame:
    """The Frame of a TrackedObjects' n objects, and the extras of the kept ones, from what either decoder reads:
    `get(path)`, the (n,) or (n, k) values of a field path of TrackedObject; per object its most probable label,
    footprint extent (x, y), and, for the extras, its (label, probability) pairs and footprint points, each as
    (padded rows, count per row): `classes` (n, c, 2) float64, `footprints` (n, p, 3) float32."""
    pose = 'kinematics.pose_with_covariance.pose.'
    lin = 'kinematics.twist_with_covariance.twist.linear.'
    xyz = np.stack([get(pose + 'position.' + c) for c in 'xyz'], axis=1).reshape(n, 3)
    q = np.stack([get(pose + 'orientation.' + c) for c in 'xyzw'], axis=1).reshape(n, 4)
    tw = np.stack([get(lin + 'x'), get(lin + 'y')], axis=1).reshape(n, 2)
    stype = get('shape.type').astype(np.int64)
    dims3 = np.stack([get('shape.dimensions.' + c) for c in 'xyz'], axis=1).reshape(n, 3)
    with np.errstate(all='ignore'):  # inf / NaN inputs are rejected row by row, not warned about
        out, keep, all_ids = _rows(n, xyz, q, tw, get('kinematics.orientation_availability').astype(np.int64),
                                   labels, stype, dims3[:, :2], ext, ids.assign(uuids, stamp), stats)
    if extras is not None:
        sel = np.flatnonzero(keep)
        sel = sel[np.argsort(all_ids[sel], kind='stable')]

        def motion(part: str, vec: str) -> np.ndarray:
            six = [get(f'kinematics.{part}.{vec}.{kind}.{c}') for kind in ('linear', 'angular') for c in 'xyz']
            return np.concatenate([np.stack(six, axis=1).reshape(n, 6),
                                   get(f'kinematics.{part}.covariance').reshape(n, 36)], axis=1)[sel]

        extras.__init__(ids=all_ids[sel].astype(np.uint32),
                        existence=get('existence_probability')[sel].astype(np.float64),
                        classes=classes[0][sel], n_cls=classes[1][sel], shape_type=stype[sel].astype(np.uint8),
                        footprint=footprints[0][sel], n_points=footprints[1][sel], dims=dims3[sel],
                        pose_cov=get('kinematics.pose_with_covariance.covariance').reshape(n, 36)[sel],
                        twist=motion('twist_with_covariance', 'twist'),
                        accel=motion('acceleration_with_covariance', 'accel'))
    return Frame(stamp=stamp, objects=out, frame_id=frame_id)


@lru_cache(maxsize=64)
def _tracked_layout(phase: int, n_cls: int, n_points: int) -> tuple[np.dtype, np.dtype]:
    """(first, later) record dtypes of a TrackedObject sequence from `phase` whose objects all have n_cls
    classifications and n_points footprint points (from the package's .msg files, `cdr.sequence_dtypes`)."""
    return cdr.sequence_dtypes(typestore(), TRACKED_OBJECT, phase=phase,
                               lengths={'classification': n_cls, 'shape.footprint.points': n_points})


def _tracked_fast(data, ids: UuidIds, stats: dict | None, extras: Extras | None, what: str) -> Frame | None:
    """`decode_tracked` of a TrackedObjects whose objects share one record layout (the same numbers of
    classifications and footprint points: a tracker's usual output), read as numpy records of the package's
    layout, without deserializing an object per object; None for any other message (mixed layouts, a non-finite
    classification probability or footprint point, a length that does not fit), which the generic decoder reads.
    Same rows, counts and extras as the generic decoder (test_node_autoware)."""
    ts = typestore()
    raw = memoryview(data).cast('B')
    stamp, frame_id, n, pos = cdr.read_header(ts, TRACKED_OBJECTS, raw, seq='objects', what=what)
    if n == 0 or pos + 4 > len(raw):
        return None
    probe = cdr.record_dtype(ts, TRACKED_OBJECT, phase=(pos - 4) % 8, lengths={'classification': 0,
                                                                                 'shape.footprint.points': 0})
    at = pos + cdr.offset_of(probe, '#classification')
    if at + 4 > len(raw):
        return None
    n_cls = int(np.frombuffer(raw, '<u4', count=1, offset=at)[0])
    probe = cdr.record_dtype(ts, TRACKED_OBJECT, phase=(pos - 4) % 8, lengths={'classification': min(n_cls, 64),
                                                                                 'shape.footprint.points': 0})
    at = pos + cdr.offset_of(probe, 'shape.footprint.#points')
    if n_cls > 64 or at + 4 > len(raw):
        return None
    n_points = int(np.frombuffer(raw, '<u4', count=1, offset=at)[0])
    if n_points > 64:
        return None
    try:
        first, later = _tracked_layout((pos - 4) % 8, n_cls, n_points)
    except cdr.LayoutError:
        return None
    end = pos + first.itemsize + (n - 1) * later.itemsize
    if not end <= len(raw) <= end + 3:
        return None
    head = np.frombuffer(raw, first, count=1, offset=pos)
    tail = np.frombuffer(raw, later, count=n - 1, offset=pos + first.itemsize)

    def get(path: str) -> np.ndarray:
        a, b = head, tail
        for name in path.split('.'):
            a, b = a[name], b[name]
        return np.concatenate([a, b])

    if not ((get('#classification') == n_cls).all() and (get('shape.footprint.#points') == n_points).all()):
        return None
    prob = get('classification.probability').reshape(n, n_cls) if n_cls else np.zeros((n, 0), np.float32)
    if n_points:
        points = get('shape.footprint.points').reshape(n, n_points)
        fp = np.stack([points['x'], points['y'], points['z']], axis=-1)
    else:
        fp = np.zeros((n, 0, 3), np.float32)
    if not (np.isfinite(prob).all() and np.isfinite(fp).all()):
        return None  # Python's max and min (the generic decoder's) and numpy's differ on NaN
    label = get('classification.label').reshape(n, n_cls) if n_cls else np.zeros((n, 0), np.uint8)
    labels = (label[np.arange(n), np.argmax(prob, axis=1)].astype(np.int64) if n_cls
              else np.full(n, constant('UNKNOWN'), np.int64))
    ext = np.zeros((n, 2))
    polygon = np.flatnonzero(get('shape.type') == constant('POLYGON')) if n_points else np.zeros(0, np.int64)
    if polygon.size:
        f = fp[polygon, :, :2].astype(np.float64)
        ext[polygon] = f.max(axis=1) - f.min(axis=1)
    uuid = get('object_id.uuid').reshape(n, 16).tobytes()
    uuids = [uuid[16 * i:16 * i + 16] for i in range(n)]
    classes = (np.stack([label, prob], axis=-1).astype(np.float64), np.full(n, n_cls, np.int64))
    return _objects_frame(get, n, stamp, frame_id, uuids, labels, ext, classes, (fp, np.full(n, n_points, np.int64)),
                          ids, stats, extras)


def decode_tracked(data: bytes | memoryview, ids: UuidIds, *, stats: dict | None = None,
                   extras: Extras | None = None, what: str = 'TrackedObjects') -> Frame:
    """CDR bytes of a TrackedObjects -> Frame; raises CodecError (only) for anything unusable. A message whose
    objects share one layout is read as records (`_tracked_fast`); any other by rosbags' deserializer."""
    from flash_ros.ros import codec

    register(codec.TYPESTORE)
    try:
        fast = _tracked_fast(data, ids, stats, extras, what)
    except Exception:  # noqa: BLE001 - any message the records do not fit: the generic decoder accepts or names it
        fast = None
    if fast is not None:
        return fast
    try:
        msg = codec.TYPESTORE.deserialize_cdr(data, TRACKED_OBJECTS)
    except Exception as exc:  # rosbags raises several types for malformed CDR
        raise CodecError(f'{what}: not a valid TrackedObjects CDR message: {exc}') from None
    try:
        with np.errstate(all='ignore'):  # inf / NaN inputs are rejected row by row, not warned about
            return tracked_to_frame(msg, ids, stats=stats, extras=extras)
    except (TypeError, ValueError, AttributeError, OverflowError, UnicodeDecodeError) as exc:
        if isinstance(exc, CodecError):
            raise
        raise CodecError(f'{what}: unusable TrackedObjects: {type(exc).__name__}: {exc}') from None


# --------------------------------------------------------------------------- CDR writers (layouts from the package)

def _header_record(msgtype: str, stamp: tuple[int, int], frame_id: str, n: int) -> np.ndarray:
    return cdr.header_record(typestore(), msgtype, stamp=stamp, frame_id=frame_id, seq='objects', n=n)


@njit
def _half_turn(yaw):
    """sin and cos of yaw / 2 (libm's, value by value: numpy's float64 sin and cos took 2-4x as long on the
    writer's poses, and float32 ones would round the quaternion)."""
    s, c = np.empty(yaw.size), np.empty(yaw.size)
    for i in range(yaw.size):
        h = yaw[i] / 2.0
        s[i], c[i] = math.sin(h), math.cos(h)
    return s, c


def warm_kernels() -> None:
    """Compile or load `_half_turn` (`make build`; the node's `warm_io` encodes a PredictedObjects too)."""
    _half_turn(np.zeros(1))


def _set_pose(view, x, y, z, yaw) -> None:
    """geometry_msgs/Pose fields of a record view from positions and yaw (rotation about z only)."""
    view['position']['x'], view['position']['y'], view['position']['z'] = x, y, z
    yaw = np.ascontiguousarray(yaw, np.float64)
    s, c = _half_turn(yaw.reshape(-1))
    view['orientation']['z'], view['orientation']['w'] = s.reshape(yaw.shape), c.reshape(yaw.shape)


def _set_vector6(view, linear_angular: np.ndarray) -> None:
    """linear.x .. angular.z of a Twist / Accel record view from 6 values."""
    for i, (part, axis) in enumerate((p, a) for p in ('linear', 'angular') for a in 'xyz'):
        view[part][axis] = linear_angular[i]


@lru_cache(maxsize=1)
def _class_labels() -> np.ndarray:
    """ObjectClass code -> Autoware label."""
    return np.array([class_label(v) for v in range(max(ObjectClass) + 1)], np.uint8)


def _object_dtype(ts, phase: int, n_cls: int, n_paths: int, poses: int, n_points: int) -> np.dtype:
    lengths = {'classification': n_cls, 'kinematics.predicted_paths': n_paths, 'shape.footprint.points': n_points}
    if n_paths:
        lengths['kinematics.predicted_paths.path'] = poses
    return cdr.record_dtype(ts, PREDICTED_OBJECT, phase=phase, lengths=lengths)


def encode_predicted_objects(pred: Predictions, objects: np.ndarray, ids: UuidIds, *, header_stamp: tuple[int, int],
                             steps: int, output_dt: float, extras: Extras | None = None) -> bytes:
    """CDR bytes of a PredictedObjects: per object one PredictedPath per goal (most likely first).

    Each path starts at the object's current pose (x, y, z, yaw of `objects`), then one pose
    per output step, `time_step` = output_dt, confidence = the goal's posterior. Existence,
    classification, shape and the initial covariances / twist / accel are copied from the
    input when it was a TrackedObjects (`extras`), else derived from the table row (bounding
    box length x width, object-frame speed, zero covariances).

    Vectorised: each object's record layout (it depends on its counts and on where it starts)
    is looked up once, then all objects of one layout are filled together.
    """
    from flash_ros.ros.typed import mode_order

    ts = typestore()
    objs = np.asarray(objects)
    objs = objs[np.argsort(objs['id'], kind='stable')]
    n = objs.size
    table = np.asarray(pred.table)
    k = int(steps)
    m = table.size // k if table.size else 0
    kp = k + 1
    head = _header_record(PREDICTED_OBJECTS, header_stamp, pred.frame_id, n)
    if m:
        # the pairs in mode order, field by field (numpy's gather of whole 53-byte records is ~5x slower)
        order = mode_order(table, k)
        grid = table.reshape(m, k)
        first_id = grid['id'][order, 0]
        starts = np.searchsorted(first_id, objs['id'], side='left')
        ends = np.searchsorted(first_id, objs['id'], side='right')
        agent_of = np.searchsorted(objs['id'], first_id)
        px, py, pyaw = (np.empty((m, kp)) for _ in range(3))
        px[:, 0], py[:, 0], pyaw[:, 0] = objs['x'][agent_of], objs['y'][agent_of], objs['yaw'][agent_of]
        px[:, 1:], py[:, 1:], pyaw[:, 1:] = grid['x'][order], grid['y'][order], grid['yaw'][order]
        pz = objs['z'][agent_of].astype(np.float64)
        confidence = grid['probability'][order, 0].astype(np.float32)
    else:
        starts = ends = np.zeros(n, np.int64)
    ns = int(round(output_dt * 1e9))
    # per object, what the input gave (extras, by id) or the defaults from the table row
    ex = extras if extras is not None else Extras()
    row = ex.rows_of(objs['id'])
    has = row >= 0
    got = row[has]
    existence = np.ones(n, np.float32)
    existence[has] = ex.existence[got]
    label = _class_labels()[np.minimum(objs['class'], _class_labels().size - 1)]
    own_cls = np.zeros(n, bool)
    own_cls[has] = ex.n_cls[got] > 0  # an input object without classifications gets its class's label
    n_cls = np.ones(n, np.int64)
    n_cls[own_cls] = ex.n_cls[row[own_cls]]
    pose_cov, twist, accel = np.zeros((n, 36)), np.zeros((n, 42)), np.zeros((n, 42))
    twist[:, 0] = np.hypot(objs['vx'].astype(np.float64), objs['vy'].astype(np.float64))
    pose_cov[has], twist[has], accel[has] = ex.pose_cov[got], ex.twist[got], ex.accel[got]
    dims = np.stack([objs['length'], objs['width'], np.full(n, DEFAULT_HEIGHT)], axis=1).astype(np.float64)
    dims[has] = ex.dims[got]
    shape_type = np.full(n, constant('BOUNDING_BOX'), np.uint8)
    shape_type[has] = ex.shape_type[got]
    n_points = np.zeros(n, np.int64)
    n_points[has] = ex.n_points[got]
    uuid = ids.uuid_rows(objs['id'])
    # layouts and offsets, object by object; then one vectorised fill per layout
    counts = (ends - starts).tolist()
    groups: dict[np.dtype, list[int]] = {}
    layouts: dict[tuple[int, int, int, int], np.dtype] = {}
    pos = head.itemsize
    for a, (c, paths, points) in enumerate(zip(n_cls.tolist(), counts, n_points.tolist(), strict=True)):
        key = (pos % 8, c, paths, points)
        dt = layouts.get(key)
        if dt is None:
            dt = layouts[key] = _object_dtype(ts, *key[:3], kp, key[3])
        pos += dt.itemsize
        groups.setdefault(dt, []).append(a)
    parts: list = [head.tobytes()] + [b''] * n
    for dt, members in groups.items():
        idx = np.array(members)
        o = objs[idx]
        rec = np.zeros(idx.size, dt)
        rec['object_id']['uuid'] = uuid[idx]
        rec['existence_probability'] = existence[idx]
        c = int(n_cls[idx[0]])
        rec['#classification'] = c
        cls = np.zeros((idx.size, c, 2))
        mine = own_cls[idx]
        if mine.any():
            cls[mine] = ex.classes[row[idx[mine]], :c]
        if c == 1:  # the defaults: the class's label, probability 1
            cls[~mine, 0, 0], cls[~mine, 0, 1] = label[idx[~mine]], 1.0
        rec['classification']['label'], rec['classification']['probability'] = cls[:, :, 0], cls[:, :, 1]
        kin = rec['kinematics']
        pose = kin['initial_pose_with_covariance']
        _set_pose(pose['pose'], o['x'], o['y'], o['z'], o['yaw'])
        pose['covariance'] = pose_cov[idx]
        tw = kin['initial_twist_with_covariance']
        _set_vector6(tw['twist'], twist[idx, :6].T)
        tw['covariance'] = twist[idx, 6:]
        acc = kin['initial_acceleration_with_covariance']
        _set_vector6(acc['accel'], accel[idx, :6].T)
        acc['covariance'] = accel[idx, 6:]
        n_paths = counts[members[0]]
        kin['#predicted_paths'] = n_paths
        if n_paths:
            rows = starts[idx][:, None] + np.arange(n_paths)
            paths = kin['predicted_paths']
            paths['#path'] = kp
            _set_pose(paths['path'], px[rows], py[rows], pz[rows][:, :, None], pyaw[rows])
            paths['time_step']['sec'], paths['time_step']['nanosec'] = ns // 1_000_000_000, ns % 1_000_000_000
            paths['confidence'] = confidence[rows]
        sh = rec['shape']
        sh['type'] = shape_type[idx]
        points = int(n_points[idx[0]])
        sh['footprint']['#points'] = points
        if points:
            fp = ex.footprint[row[idx], :points]
            pts = sh['footprint']['points']
            pts['x'], pts['y'], pts['z'] = fp[:, :, 0], fp[:, :, 1], fp[:, :, 2]
        d = dims[idx]
        sh['dimensions']['x'], sh['dimensions']['y'], sh['dimensions']['z'] = d[:, 0], d[:, 1], d[:, 2]
        raw = memoryview(rec).cast('B')
        for j, a in enumerate(members):
            parts[a + 1] = raw[j * dt.itemsize:(j + 1) * dt.itemsize]
    return cdr.ENCAPSULATION + b''.join(parts)


def encode_tracked_objects(frame: Frame) -> bytes:
    """Frame -> CDR bytes of an autoware_perception_msgs/TrackedObjects (vectorised; for bags and tests).

    UUID = the id as a little-endian uint32 + 12 zero bytes; orientation AVAILABLE from yaw; the
    twist in the object frame; classification from the class (probability 1); a bounding box
    length x width x DEFAULT_HEIGHT; zero covariances.
    """
    objs = np.asarray(frame.objects, dtype=OBJECT_DTYPE)
    n = objs.size
    ns = int(round(frame.stamp * 1e6)) * 1000
    head = _header_record(TRACKED_OBJECTS, (ns // 1_000_000_000, ns % 1_000_000_000), frame.frame_id, n)
    if n == 0:
        return cdr.ENCAPSULATION + head.tobytes()
    first, rest = cdr.sequence_dtypes(typestore(), TRACKED_OBJECT, phase=head.itemsize % 8,
                                      lengths={'classification': 1, 'shape.footprint.points': 0})
    yaw = objs['yaw'].astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = objs['vx'].astype(np.float64), objs['vy'].astype(np.float64)
    label = _class_labels()[np.minimum(objs['class'], _class_labels().size - 1)]
    blocks = [head.tobytes()]
    for dt, sl in ((first, slice(0, 1)), (rest, slice(1, n))):
        o = objs[sl]
        rec = np.zeros(o.size, dt)
        rec['object_id']['uuid'][:, :4] = o['id'].astype('<u4').view(np.uint8).reshape(-1, 4)
        rec['existence_probability'], rec['#classification'] = 1.0, 1
        rec['classification']['label'][:, 0] = label[sl]
        rec['classification']['probability'] = 1.0
        kin = rec['kinematics']
        _set_pose(kin['pose_with_covariance']['pose'], o['x'], o['y'], o['z'], yaw[sl])
        kin['orientation_availability'] = constant('AVAILABLE')
        lin = kin['twist_with_covariance']['twist']['linear']
        lin['x'] = c[sl] * vx[sl] + s[sl] * vy[sl]
        lin['y'] = -s[sl] * vx[sl] + c[sl] * vy[sl]
        rec['shape']['type'] = constant('BOUNDING_BOX')
        dims = rec['shape']['dimensions']
        dims['x'], dims['y'], dims['z'] = o['length'], o['width'], DEFAULT_HEIGHT
        blocks.append(rec.tobytes())
    return cdr.ENCAPSULATION + b''.join(blocks)
