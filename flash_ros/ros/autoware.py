"""Autoware interop: autoware_perception_msgs/TrackedObjects in, PredictedObjects out, as pure conversions.

Message layouts are Autoware's documented field lists (autoware_msgs, autoware_perception_msgs),
kept here as .msg text (`MSG_DEFINITIONS`): rosbags registers them to read and write bags
without the package, and the test-only stand-in package (test/interfaces/) must have exactly
these fields (test_node_autoware.py checks it), so its DDS type names and CDR layout are
Autoware's.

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
  MOTORCYCLE / BICYCLE -> motorcycle; PEDESTRIAN and UNKNOWN are not predicted (counted).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from flash_ros.core.frame import OBJECT_DTYPE, Frame, ObjectClass, Predictions
from flash_ros.data.codec import OBJECT_DEFAULTS, CodecError, ns_to_stamp

PKG = 'autoware_perception_msgs'
TRACKED_OBJECTS = f'{PKG}/msg/TrackedObjects'
PREDICTED_OBJECTS = f'{PKG}/msg/PredictedObjects'

#: Autoware's message definitions (the fields flash_ros reads and writes; constants included).
MSG_DEFINITIONS: dict[str, str] = {
    'ObjectClassification': """uint8 UNKNOWN=0
uint8 CAR=1
uint8 TRUCK=2
uint8 BUS=3
uint8 TRAILER=4
uint8 MOTORCYCLE=5
uint8 BICYCLE=6
uint8 PEDESTRIAN=7

uint8 label
float32 probability
""",
    'Shape': """uint8 BOUNDING_BOX=0
uint8 CYLINDER=1
uint8 POLYGON=2

uint8 type
geometry_msgs/Polygon footprint
geometry_msgs/Vector3 dimensions
""",
    'TrackedObjectKinematics': """uint8 UNAVAILABLE=0
uint8 SIGN_UNKNOWN=1
uint8 AVAILABLE=2

geometry_msgs/PoseWithCovariance pose_with_covariance
uint8 orientation_availability
geometry_msgs/TwistWithCovariance twist_with_covariance
geometry_msgs/AccelWithCovariance acceleration_with_covariance
bool is_stationary
""",
    'TrackedObject': """unique_identifier_msgs/UUID object_id
float32 existence_probability
ObjectClassification[] classification
TrackedObjectKinematics kinematics
Shape shape
""",
    'TrackedObjects': """std_msgs/Header header
TrackedObject[] objects
""",
    'PredictedPath': """geometry_msgs/Pose[<=100] path
builtin_interfaces/Duration time_step
float32 confidence
""",
    'PredictedObjectKinematics': """geometry_msgs/PoseWithCovariance initial_pose_with_covariance
geometry_msgs/TwistWithCovariance initial_twist_with_covariance
geometry_msgs/AccelWithCovariance initial_acceleration_with_covariance
PredictedPath[<=100] predicted_paths
""",
    'PredictedObject': """unique_identifier_msgs/UUID object_id
float32 existence_probability
ObjectClassification[] classification
PredictedObjectKinematics kinematics
Shape shape
""",
    'PredictedObjects': """std_msgs/Header header
PredictedObject[] objects
""",
}

UNKNOWN, CAR, TRUCK, BUS, TRAILER, MOTORCYCLE, BICYCLE, PEDESTRIAN = range(8)
BOUNDING_BOX, CYLINDER, POLYGON = range(3)
UNAVAILABLE, SIGN_UNKNOWN, AVAILABLE = range(3)
#: Poses of a PredictedPath (Pose[<=100]); longer predictions are cut there.
MAX_PATH_POSES = 100
MAX_PATHS = 100
#: Below this speed [m/s] the velocity's direction is noise (as core/history.py).
MIN_HEADING_SPEED = 0.5

#: Autoware label -> ObjectClass; -1 = not predicted.
LABEL_CLASS = np.array([-1, ObjectClass.CAR, ObjectClass.TRUCK, ObjectClass.TRUCK, ObjectClass.TRUCK,
                        ObjectClass.MOTORCYCLE, ObjectClass.MOTORCYCLE, -1], dtype=np.int16)
#: ObjectClass -> Autoware label (for the output of a table input).
CLASS_LABEL = {int(ObjectClass.UNKNOWN): UNKNOWN, int(ObjectClass.CAR): CAR, int(ObjectClass.TRUCK): TRUCK,
               int(ObjectClass.MOTORCYCLE): MOTORCYCLE}


def register(typestore) -> None:
    """Add Autoware's types (MSG_DEFINITIONS) to a rosbags typestore (idempotent)."""
    from rosbags.typesys import get_types_from_msg

    if TRACKED_OBJECTS in typestore.types:
        return
    types = {}
    for name, text in MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, f'{PKG}/msg/{name}'))
    typestore.register(types)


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
    out = np.where((avail == UNAVAILABLE) & moving, course, yaw)
    against = (avail == SIGN_UNKNOWN) & moving & (np.cos(yaw - course) < 0.0)
    out = np.where(against, yaw + np.pi, out)
    return np.arctan2(np.sin(out), np.cos(out))


def shape_size(shape_type, dims_x, dims_y, footprint_extent) -> tuple[np.ndarray, np.ndarray]:
    """(length, width) [m] from Autoware shapes; footprint_extent = (n, 2) x / y extent of each polygon."""
    t = np.asarray(shape_type)
    dx, dy = np.asarray(dims_x, np.float64), np.asarray(dims_y, np.float64)
    ext = np.asarray(footprint_extent, np.float64).reshape(-1, 2)
    length = np.where(t == POLYGON, ext[:, 0], dx)
    width = np.where(t == POLYGON, ext[:, 1], np.where(t == CYLINDER, dx, dy))
    good = np.isfinite(length) & np.isfinite(width) & (length > 0) & (width > 0)
    return (np.where(good, length, OBJECT_DEFAULTS['length']), np.where(good, width, OBJECT_DEFAULTS['width']))


def classify(labels: np.ndarray) -> np.ndarray:
    """Autoware labels (the most probable of each object) -> ObjectClass codes; -1 = not predicted."""
    lab = np.asarray(labels, dtype=np.int64)
    out = np.full(lab.shape, -1, np.int16)
    ok = (lab >= 0) & (lab < LABEL_CLASS.size)
    out[ok] = LABEL_CLASS[lab[ok]]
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
        """The UUID of an id (for the output); an id not from a UUID gets its little-endian bytes, zero padded."""
        return self.uuids.get(int(object_id)) or struct.pack('<I', int(object_id)) + bytes(12)


# --------------------------------------------------------------------------- TrackedObjects -> Frame

@dataclass
class Extras:
    """Per object of the last input frame, what PredictedObjects copies back (keyed by id)."""

    existence: dict[int, float] = field(default_factory=dict)
    classification: dict[int, list[tuple[int, float]]] = field(default_factory=dict)
    shape: dict[int, tuple[int, np.ndarray, np.ndarray]] = field(default_factory=dict)  # type, footprint (k, 3), dims
    pose_cov: dict[int, np.ndarray] = field(default_factory=dict)
    twist: dict[int, np.ndarray] = field(default_factory=dict)  # 6 + 36
    accel: dict[int, np.ndarray] = field(default_factory=dict)  # 6 + 36


def tracked_to_frame(msg, ids: UuidIds, *, stats: dict | None = None, extras: Extras | None = None) -> Frame:
    """A deserialized TrackedObjects (rosbags or rclpy object) -> Frame of the predictable objects.

    stats receives received / not_predicted (pedestrians, unknowns) / nonfinite / duplicates (a UUID
    repeated in the message; the first is kept) / rejected counts.
    """
    stamp = ns_to_stamp(msg.header.stamp.sec, msg.header.stamp.nanosec)
    objs = list(msg.objects)
    n = len(objs)
    q = np.zeros((n, 4))
    pos = np.zeros((n, 3))
    tw = np.zeros((n, 2))
    avail = np.zeros(n, np.int64)
    labels = np.zeros(n, np.int64)
    stype = np.zeros(n, np.int64)
    dims = np.zeros((n, 2))
    ext = np.zeros((n, 2))
    uuids = []
    for i, o in enumerate(objs):
        k = o.kinematics
        p = k.pose_with_covariance.pose
        pos[i] = (p.position.x, p.position.y, p.position.z)
        q[i] = (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
        lin = k.twist_with_covariance.twist.linear
        tw[i] = (lin.x, lin.y)
        avail[i] = k.orientation_availability
        cls = list(o.classification)
        labels[i] = max(cls, key=lambda c: c.probability).label if cls else UNKNOWN
        sh = o.shape
        stype[i] = sh.type
        dims[i] = (sh.dimensions.x, sh.dimensions.y)
        if sh.type == POLYGON and len(sh.footprint.points):
            fx = [pt.x for pt in sh.footprint.points]
            fy = [pt.y for pt in sh.footprint.points]
            ext[i] = (max(fx) - min(fx), max(fy) - min(fy))
        uuids.append(bytes(bytearray(o.object_id.uuid)))
        if len(uuids[-1]) != 16:
            raise CodecError(f'TrackedObjects: object {i} has a UUID of {len(uuids[-1])} bytes, expected 16')
    cls_code = classify(labels)
    yaw_q = quaternion_yaw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    vx, vy = twist_to_map(tw[:, 0], tw[:, 1], yaw_q)
    yaw = heading(yaw_q, vx, vy, avail)
    length, width = shape_size(stype, dims[:, 0], dims[:, 1], ext)
    all_ids = ids.assign(uuids, stamp)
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
    if extras is not None:
        extras.__init__()
        for i in np.flatnonzero(keep).tolist():
            o, key = objs[i], int(all_ids[i])
            k = o.kinematics
            extras.existence[key] = float(o.existence_probability)
            extras.classification[key] = [(int(c.label), float(c.probability)) for c in o.classification]
            fp = np.array([[pt.x, pt.y, pt.z] for pt in o.shape.footprint.points], np.float32).reshape(-1, 3)
            d = o.shape.dimensions
            extras.shape[key] = (int(o.shape.type), fp, np.array([d.x, d.y, d.z]))
            extras.pose_cov[key] = np.asarray(k.pose_with_covariance.covariance, np.float64)
            t = k.twist_with_covariance
            extras.twist[key] = np.r_[t.twist.linear.x, t.twist.linear.y, t.twist.linear.z,
                                      t.twist.angular.x, t.twist.angular.y, t.twist.angular.z,
                                      np.asarray(t.covariance, np.float64)]
            a = k.acceleration_with_covariance
            extras.accel[key] = np.r_[a.accel.linear.x, a.accel.linear.y, a.accel.linear.z,
                                      a.accel.angular.x, a.accel.angular.y, a.accel.angular.z,
                                      np.asarray(a.covariance, np.float64)]
    return Frame(stamp=stamp, objects=out, frame_id=msg.header.frame_id)


def decode_tracked(data: bytes | memoryview, ids: UuidIds, *, stats: dict | None = None,
                   extras: Extras | None = None, what: str = 'TrackedObjects') -> Frame:
    """CDR bytes of a TrackedObjects -> Frame; raises CodecError (only) for anything unusable."""
    from flash_ros.data import codec

    register(codec.TYPESTORE)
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


# --------------------------------------------------------------------------- Predictions -> PredictedObjects CDR

class _Cdr:
    """Little-endian CDR writer (alignment counted from after the 4-byte encapsulation).

    Pieces are collected and joined once (a growing bytearray re-copies itself many times over
    a 2 MB message); `n` is the length written so far."""

    def __init__(self) -> None:
        self.parts: list = [b'\0\x01\0\0']
        self.n = 4

    def add(self, data) -> None:
        self.parts.append(data)
        self.n += len(data) if not isinstance(data, memoryview) else data.nbytes

    def align(self, k: int) -> None:
        pad = -(self.n - 4) % k
        if pad:
            self.add(bytes(pad))

    def pack(self, fmt: str, *values, align: int) -> None:
        self.align(align)
        self.add(struct.pack('<' + fmt, *values))

    def string(self, text: str) -> None:
        raw = text.encode() + b'\0'
        self.pack('I', len(raw), align=4)
        self.add(raw)

    def f64(self, arr: np.ndarray) -> None:
        self.align(8)
        self.add(np.ascontiguousarray(arr, dtype='<f8').tobytes())

    def bytes(self) -> bytes:
        return b''.join(self.parts)


def _path_dtype(k: int) -> np.dtype:
    """PredictedPath with k poses in CDR, starting 4 bytes past an 8-aligned offset: 16 + 56 k bytes."""
    return np.dtype({'names': ['n_poses', 'poses', 'sec', 'nanosec', 'confidence'],
                     'formats': ['<u4', ('<f8', (k, 7)), '<i4', '<u4', '<f4'],
                     'offsets': [0, 4, 4 + 56 * k, 8 + 56 * k, 12 + 56 * k], 'itemsize': 16 + 56 * k})


_ZERO36 = np.zeros(36)
_ZERO42 = np.zeros(42)


def encode_predicted_objects(pred: Predictions, objects: np.ndarray, ids: UuidIds, *, header_stamp: tuple[int, int],
                             steps: int, output_dt: float, extras: Extras | None = None) -> bytes:
    """CDR bytes of a PredictedObjects: per object one PredictedPath per goal.

    Each path starts at the object's current pose (x, y, z, yaw of `objects`), then one pose
    per output step (cut at MAX_PATH_POSES), `time_step` = output_dt, confidence = the goal's
    posterior. Existence, classification, shape and the initial covariances / twist / accel
    are copied from the input when it was a TrackedObjects (`extras`), else derived from the
    table row (bounding box length x width, object-frame speed, zero covariances).
    """
    from flash_ros.ros.typed import mode_order

    objs = np.asarray(objects)
    objs = objs[np.argsort(objs['id'], kind='stable')]
    table = np.asarray(pred.table)
    k = int(steps)
    m = table.size // k if table.size else 0
    w = _Cdr()
    w.pack('iI', *header_stamp, align=4)
    w.string(pred.frame_id)
    w.pack('I', objs.size, align=4)
    if m:
        grid = table.reshape(m, k)[mode_order(table, k)]
        first = grid[:, 0]
        starts = np.searchsorted(first['id'], objs['id'], side='left')
        ends = np.searchsorted(first['id'], objs['id'], side='right')
        kp = min(k + 1, MAX_PATH_POSES)
        poses = np.zeros((m, kp, 7))
        agent_of = np.searchsorted(objs['id'], first['id'])
        poses[:, 0, 0], poses[:, 0, 1] = objs['x'][agent_of], objs['y'][agent_of]
        yaw = np.empty((m, kp))
        yaw[:, 0] = objs['yaw'][agent_of]
        poses[:, 1:, 0], poses[:, 1:, 1] = grid['x'][:, :kp - 1], grid['y'][:, :kp - 1]
        yaw[:, 1:] = grid['yaw'][:, :kp - 1]
        poses[:, :, 2] = objs['z'][agent_of][:, None]
        poses[:, :, 5], poses[:, :, 6] = np.sin(yaw / 2.0), np.cos(yaw / 2.0)
        # every PredictedPath starts 4 bytes after an 8-aligned offset (its object's paths count follows the
        # float64 acceleration covariance), so all paths share one fixed layout: one vectorised record array
        ns = int(round(output_dt * 1e9))
        dt = _path_dtype(kp)
        path_size = dt.itemsize
        raw = np.empty((m, path_size), np.uint8)  # byte-wise row copies: the float64 poses sit at offset 4
        raw[:, 0:4] = np.frombuffer(struct.pack('<I', kp), np.uint8)
        raw[:, 4:4 + 56 * kp] = poses.reshape(m, -1).view(np.uint8)
        raw[:, 4 + 56 * kp:12 + 56 * kp] = np.frombuffer(struct.pack('<iI', ns // 1_000_000_000, ns % 1_000_000_000),
                                                         np.uint8)
        raw[:, 12 + 56 * kp:] = first['probability'].astype('<f4').view(np.uint8).reshape(m, 4)
        path_view = memoryview(raw).cast('B')
    else:
        starts = ends = np.zeros(objs.size, np.int64)
    ex = extras or Extras()
    # per object: the pose (position + quaternion) and, without an input to copy from, the twist and the shape,
    # prepared for all objects at once; the loop only appends bytes
    half = objs['yaw'].astype(np.float64) / 2.0
    pose = np.zeros((objs.size, 7))
    pose[:, 0], pose[:, 1], pose[:, 2] = objs['x'], objs['y'], objs['z']
    pose[:, 5], pose[:, 6] = np.sin(half), np.cos(half)
    pose_b = [r.tobytes() for r in pose]
    twist = np.zeros((objs.size, 42))
    twist[:, 0] = np.hypot(objs['vx'].astype(np.float64), objs['vy'].astype(np.float64))
    dims = np.stack([objs['length'].astype(np.float64), objs['width'].astype(np.float64),
                     np.full(objs.size, DEFAULT_HEIGHT)], axis=1)
    zero36, zero42 = _ZERO36.tobytes(), _ZERO42.tobytes()
    for a, (key, cls_code) in enumerate(zip(objs['id'].tolist(), objs['class'].tolist(), strict=True)):
        w.add(ids.uuid(key))
        w.pack('f', ex.existence.get(key, 1.0), align=4)
        cls = ex.classification.get(key) or [(CLASS_LABEL.get(cls_code, UNKNOWN), 1.0)]
        w.pack('I', len(cls), align=4)
        for label, prob in cls:
            w.pack('Bxxxf', label, prob, align=4)
        w.align(8)
        w.add(pose_b[a])
        cov = ex.pose_cov.get(key)
        w.add(zero36 if cov is None else np.ascontiguousarray(cov, '<f8').tobytes())
        tw = ex.twist.get(key)
        w.add((twist[a] if tw is None else np.ascontiguousarray(tw, '<f8')).tobytes())
        acc = ex.accel.get(key)
        w.add(zero42 if acc is None else np.ascontiguousarray(acc, '<f8').tobytes())
        s, e = int(starts[a]), int(ends[a])
        e = min(e, s + MAX_PATHS)
        w.add(struct.pack('<I', e - s))  # 8-aligned here: after the float64 covariance
        if e > s:
            w.add(path_view[s * path_size:e * path_size])
        shape = ex.shape.get(key)
        if shape is None:
            w.add(b'\0')  # BOUNDING_BOX
            w.pack('I', 0, align=4)
            w.f64(dims[a])
        else:
            stype, fp, d = shape
            w.add(struct.pack('<B', stype))
            w.pack('I', len(fp), align=4)
            w.add(np.ascontiguousarray(fp, dtype='<f4').tobytes())
            w.f64(d)
    return w.bytes()




# --------------------------------------------------------------------------- Frame -> TrackedObjects CDR (bags)

#: TrackedObject with one classification and no footprint points: (name, numpy format, CDR alignment).
_TRACKED_FIELDS = (('uuid', ('u1', (16,)), 1), ('existence', '<f4', 4), ('n_cls', '<u4', 4), ('label', 'u1', 1),
                   ('cls_prob', '<f4', 4), ('pose', ('<f8', (7,)), 8), ('pose_cov', ('<f8', (36,)), 8),
                   ('avail', 'u1', 1), ('twist', ('<f8', (6,)), 8), ('twist_cov', ('<f8', (36,)), 8),
                   ('accel', ('<f8', (6,)), 8), ('accel_cov', ('<f8', (36,)), 8), ('stationary', 'u1', 1),
                   ('shape_type', 'u1', 1), ('n_points', '<u4', 4), ('dims', ('<f8', (3,)), 8))
#: Height written for every object (the NGSIM data has none) [m].
DEFAULT_HEIGHT = 1.5


def _tracked_dtype(phase: int) -> np.dtype:
    """The CDR record of one such TrackedObject starting at `phase` (offset mod 8 after the encapsulation)."""
    names, formats, offsets, r = [], [], [], 0
    for name, fmt, align in _TRACKED_FIELDS:
        r += -(phase + r) % align
        names.append(name)
        formats.append(fmt)
        offsets.append(r)
        r += np.dtype(fmt).itemsize
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': r})


def encode_tracked_objects(frame: Frame) -> bytes:
    """Frame -> CDR bytes of an autoware_perception_msgs/TrackedObjects (vectorised; for bags and tests).

    UUID = the id as a little-endian uint32 + 12 zero bytes; orientation AVAILABLE from yaw; the
    twist in the object frame; classification from the class (probability 1); a bounding box
    length x width x DEFAULT_HEIGHT; zero covariances.
    """
    objs = np.asarray(frame.objects, dtype=OBJECT_DTYPE)
    n = objs.size
    w = _Cdr()
    ns = int(round(frame.stamp * 1e6)) * 1000
    w.pack('iI', ns // 1_000_000_000, ns % 1_000_000_000, align=4)
    w.string(frame.frame_id)
    w.pack('I', n, align=4)
    if n == 0:
        return w.bytes()
    phase0 = (w.n - 4) % 8
    first = _tracked_dtype(phase0)
    rest = _tracked_dtype((phase0 + first.itemsize) % 8)
    assert ((phase0 + first.itemsize) % 8 + rest.itemsize) % 8 == (phase0 + first.itemsize) % 8
    yaw = objs['yaw'].astype(np.float64)
    c, s = np.cos(yaw), np.sin(yaw)
    vx, vy = objs['vx'].astype(np.float64), objs['vy'].astype(np.float64)
    label = np.zeros(256, np.uint8)
    for cls, lab in CLASS_LABEL.items():
        label[cls] = lab
    blocks = []
    for dt, sl in ((first, slice(0, 1)), (rest, slice(1, n))):
        o = objs[sl]
        rec = np.zeros(o.size, dt)
        rec['uuid'][:, :4] = o['id'].astype('<u4').view(np.uint8).reshape(-1, 4)
        rec['existence'], rec['n_cls'], rec['cls_prob'] = 1.0, 1, 1.0
        rec['label'] = label[o['class']]
        pose = rec['pose']
        pose[:, 0], pose[:, 1], pose[:, 2] = o['x'], o['y'], o['z']
        pose[:, 5], pose[:, 6] = np.sin(yaw[sl] / 2.0), np.cos(yaw[sl] / 2.0)
        rec['avail'] = AVAILABLE
        rec['twist'][:, 0] = c[sl] * vx[sl] + s[sl] * vy[sl]
        rec['twist'][:, 1] = -s[sl] * vx[sl] + c[sl] * vy[sl]
        rec['shape_type'] = BOUNDING_BOX
        rec['dims'][:, 0], rec['dims'][:, 1], rec['dims'][:, 2] = o['length'], o['width'], DEFAULT_HEIGHT
        blocks.append(rec.tobytes())
    return w.bytes() + b''.join(blocks)
