"""flash_msgs/PredictedAgents: the node's typed output, written as CDR straight from the prediction table.

Why a hand-written encoder: a frame of 150 agents has about 900 modes of 50 points each, and
building that many rclpy message objects costs tens of milliseconds. The message layout was
chosen so that the CDR bytes of every mode are one fixed-layout numpy record (see the offsets
below): each agent block (state + mode count) is 64 bytes and each mode 32 + 40 * k bytes,
both multiples of 8, so every block starts 8-aligned and has the same padding. The whole
message is then a few vectorised field assignments and one `bytes.join` of 2 slices per agent.
The layout is checked against rclpy's deserializer (test_node_typed.py).

Message design (interfaces/flash_msgs/msg, docs/node.md): per agent its state and one mode
per goal, most probable first; each mode has goal type, goal id, destination lane, posterior,
time step and one point per output step with x, y (float64), yaw, speed, the 2x2 position
covariance and t. A planner reads `modes[0]`, a safety layer every mode.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from flash_ros.core.frame import OBJECT_DTYPE, PREDICTION_DTYPE, AgentState, Frame, Predictions
from flash_ros.data.codec import CodecError, stamp_to_ns

PREDICTED_AGENTS = 'flash_msgs/msg/PredictedAgents'
TRACKED_OBJECTS = 'flash_msgs/msg/TrackedObjects'
#: Goal id of the constant-velocity mode (predictor.CV_GOAL_ID, PredictedMode.CONSTANT_VELOCITY_GOAL).
CV_GOAL = 0xFFFFFFFF

#: TrajectoryPoint in CDR (8-aligned start): 40 bytes, no padding.
POINT_DTYPE = np.dtype({'names': ['x', 'y', 'yaw', 'speed', 'cov_xx', 'cov_xy', 'cov_yy', 't'],
                        'formats': ['<f8', '<f8', '<f4', '<f4', '<f4', '<f4', '<f4', '<f4'],
                        'offsets': [0, 8, 16, 20, 24, 28, 32, 36], 'itemsize': 40})
#: TrackedObject in a CDR sequence (8-aligned start): 45 bytes of fields, the next element 8-aligned at 48.
OBJECT_MSG_DTYPE = np.dtype({'names': ['x', 'y', 'z', 'yaw', 'vx', 'vy', 'length', 'width', 'id', 'class'],
                             'formats': ['<f8', '<f8', '<f4', '<f4', '<f4', '<f4', '<f4', '<f4', '<u4', 'u1'],
                             'offsets': [0, 8, 16, 20, 24, 28, 32, 36, 40, 44], 'itemsize': 48})
#: PredictedAgent's AgentState plus the mode count, in CDR from an 8-aligned start: 64 bytes.
AGENT_DTYPE = np.dtype({'names': ['x', 'y', 'z', 'yaw', 'vx', 'vy', 'speed', 'accel', 'length', 'width', 'id', 'lane',
                                  'object_class', 'off_map', 'n_modes'],
                        'formats': ['<f8', '<f8', '<f4', '<f4', '<f4', '<f4', '<f4', '<f4', '<f4', '<f4', '<u4', '<i4',
                                    'u1', 'u1', '<u4'],
                        'offsets': [0, 8, 16, 20, 24, 28, 32, 36, 40, 44, 48, 52, 56, 57, 60], 'itemsize': 64})


#: PREDICTION_DTYPE's x .. cov_yy are 36 contiguous bytes laid out as TrajectoryPoint's first 36: one
#: 36-byte block copy per point instead of seven field copies.
_X = PREDICTION_DTYPE.fields['x'][1]
assert [PREDICTION_DTYPE.fields[n][1] - _X for n in POINT_DTYPE.names[:-1]] == \
    [POINT_DTYPE.fields[n][1] for n in POINT_DTYPE.names[:-1]], 'PREDICTION_DTYPE and TrajectoryPoint out of step'
assert all(PREDICTION_DTYPE.fields[n][0] == POINT_DTYPE.fields[n][0] for n in POINT_DTYPE.names)
_BLOCK_SRC = np.dtype({'names': ['b'], 'formats': ['V36'], 'offsets': [_X], 'itemsize': PREDICTION_DTYPE.itemsize})
_BLOCK_DST = np.dtype({'names': ['b'], 'formats': ['V36'], 'offsets': [0], 'itemsize': POINT_DTYPE.itemsize})


def mode_dtype(k: int) -> np.dtype:
    """PredictedMode with k >= 1 points, in CDR from an 8-aligned start: 32 + 40 k bytes (4 pad bytes at 28)."""
    if k < 1:
        raise ValueError(f'a mode needs at least one point, got {k}')
    return np.dtype({'names': ['goal_type', 'goal_id', 'destination_lane', 'probability', 'sec', 'nanosec', 'n_points',
                               'points'],
                     'formats': ['u1', '<u4', '<i4', '<f4', '<i4', '<u4', '<u4', (POINT_DTYPE, (k,))],
                     'offsets': [0, 4, 8, 12, 16, 20, 24, 32], 'itemsize': 32 + 40 * k})


def destination_lane(goal_id: np.ndarray) -> np.ndarray:
    """Lane number a goal's route ends in (goal ids: lane number, +100 offset, +200 merge); -1 for CV."""
    gid = np.asarray(goal_id, dtype=np.int64)
    return np.where(gid == CV_GOAL, -1, gid % 100).astype(np.int32)


MESSAGES = ('TrackedObject', 'TrackedObjects', 'AgentState', 'TrajectoryPoint', 'PredictedMode', 'PredictedAgent',
            'PredictedAgents')


def msg_folder() -> Path:
    """The flash_msgs .msg files: the installed package (ament index), else this source checkout's interfaces/."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        return Path(get_package_share_directory('flash_msgs')) / 'msg'
    except (ImportError, PackageNotFoundError):
        here = Path(__file__).resolve().parents[2] / 'interfaces' / 'flash_msgs' / 'msg'
        if here.is_dir():
            return here
        raise FileNotFoundError('flash_msgs not found: neither in the ament index (source install/setup.bash) '
                                f'nor at {here}') from None


def register(typestore) -> None:
    """Add the flash_msgs types to a rosbags typestore, from the package's .msg text (idempotent)."""
    from rosbags.typesys import get_types_from_msg

    if PREDICTED_AGENTS in typestore.types:
        return
    folder = msg_folder()
    types = {}
    for name in MESSAGES:
        types.update(get_types_from_msg((folder / f'{name}.msg').read_text(), f'flash_msgs/msg/{name}'))
    typestore.register(types)


def steps_of(table: np.ndarray) -> int:
    """Rows per (agent, goal) pair of a prediction table (every pair has the same output times); 1 if empty."""
    if table.size == 0:
        return 1
    head = table[:4096]  # the first pair's rows are at the start (rows by id, goal, t)
    k = int(np.count_nonzero((head['id'] == head['id'][0]) & (head['goal'] == head['goal'][0])))
    if k < head.size:
        return k
    return int(np.count_nonzero((table['id'] == table['id'][0]) & (table['goal'] == table['goal'][0])))


def mode_order(table: np.ndarray, k: int) -> np.ndarray:
    """Indices of the (agent, goal) pairs of a (id, goal, t)-ordered table: by id, most probable first, then goal id."""
    grid = table.reshape(-1, k)
    return np.lexsort((grid['goal'][:, 0], -grid['probability'][:, 0].astype(np.float64), grid['id'][:, 0]))


def _duration(seconds: float) -> tuple[int, int]:
    ns = int(round(seconds * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def _header(stamp: tuple[int, int], frame_id: str, n: int) -> bytes:
    raw = frame_id.encode() + b'\0'
    head = bytearray(b'\0\x01\0\0')
    head += struct.pack('<iII', stamp[0], stamp[1], len(raw)) + raw
    head += b'\0' * (-(len(head) - 4) % 4)
    head += struct.pack('<I', n)
    if n:
        head += b'\0' * (-(len(head) - 4) % 8)  # the first agent starts with a float64
    return bytes(head)


def encode_predicted_agents(pred: Predictions, state: AgentState, objects: np.ndarray, *, header_stamp: tuple[int, int],
                            steps: int, output_dt: float, fallback_off_map: bool = True) -> bytes:
    """CDR bytes of a flash_msgs/PredictedAgents for one answered frame.

    pred: the Predictor's table (rows by id, goal, t; `steps` rows per pair); state: the
    predictor's AgentState of the frame (sorted by id; speed, accel, lane); objects: the frame's
    OBJECT_DTYPE rows of the same agents (z, yaw, vx, vy as received); the header gets
    `header_stamp` (sec, nanosec) and `pred.frame_id`. `fallback_off_map`: a single CV mode
    means "off the map" (method flash); with method cv / da every agent has one, and off_map is false.
    """
    n = len(state)
    ids = np.asarray(state.id, dtype=np.uint32)
    agents = np.zeros(n, AGENT_DTYPE)
    if n:
        objs = np.asarray(objects)
        order = np.argsort(objs['id'], kind='stable')
        pos = order[np.minimum(np.searchsorted(objs['id'], ids, sorter=order), objs.size - 1)]
        if not np.array_equal(objs['id'][pos], ids):
            raise ValueError('encode_predicted_agents: the state has ids that are not in the frame')
        src = objs[pos]
        for name in ('x', 'y'):
            agents[name] = state.x if name == 'x' else state.y
        for name in ('z', 'yaw', 'vx', 'vy'):
            agents[name] = src[name]
        agents['speed'], agents['accel'] = state.speed, state.accel
        agents['length'], agents['width'] = state.length, state.width
        agents['id'], agents['lane'], agents['object_class'] = ids, state.lane, state.cls
    table = np.asarray(pred.table)
    k = int(steps)
    m = table.size // k if table.size else 0
    blocks = [_header(header_stamp, pred.frame_id, n)]
    if m == 0:
        blocks += [a.tobytes() for a in agents]
        return b''.join(blocks)
    table = np.ascontiguousarray(table, dtype=PREDICTION_DTYPE)
    order = mode_order(table, k)
    first = table.reshape(m, k)[:, 0][order]
    modes = np.empty(m, mode_dtype(k))
    raw = modes.view(np.uint8).reshape(m, -1)
    raw[:, 1:4] = 0  # padding
    raw[:, 28:32] = 0
    modes['goal_type'] = first['goal_type']
    modes['goal_id'] = first['goal']
    modes['destination_lane'] = destination_lane(first['goal'])
    modes['probability'] = first['probability']
    modes['sec'], modes['nanosec'] = _duration(output_dt)
    modes['n_points'] = k
    points = modes['points']
    points.view(_BLOCK_DST)['b'] = table.view(_BLOCK_SRC)['b'].reshape(m, k)[order]
    points['t'] = table['t'][:k][None, :]
    agent_of = np.searchsorted(ids, first['id'])
    counts = np.bincount(agent_of, minlength=n)
    agents['n_modes'] = counts
    if fallback_off_map:
        off_map = (first['goal'] == CV_GOAL) & (counts[agent_of] == 1)
        agents['off_map'][agent_of[off_map]] = 1
    # each agent's 64-byte block goes in front of its modes (contiguous, agents in id order): one insert of
    # the agent bytes into the mode bytes, no per-agent slices
    # (in 8-byte words: both block sizes are multiples of 8)
    words = modes.dtype.itemsize // 8
    before = (np.cumsum(counts) - counts) * words  # word offset in the mode words where agent a's block goes
    body = np.insert(modes.view(np.uint64).reshape(-1), np.repeat(before, 8), agents.view(np.uint64).reshape(-1))
    return blocks[0] + body.tobytes()


# --------------------------------------------------------------------------- reading

def _read_header(raw: bytes | memoryview, what: str) -> tuple[float, str, int, int]:
    """(stamp [s], frame_id, element count, offset of the first element if 8-aligned) of header + sequence."""
    buf = memoryview(raw)
    if len(buf) < 20 or bytes(buf[:2]) != b'\0\x01':
        raise CodecError(f'{what}: not a little-endian CDR message ({len(buf)} bytes)')
    sec, nsec, slen = struct.unpack_from('<iII', buf, 4)
    end = 16 + slen
    if slen == 0 or end > len(buf) or buf[end - 1] != 0:
        raise CodecError(f'{what}: bad frame_id string (length {slen})')
    try:
        frame_id = bytes(buf[16:end - 1]).decode()
    except UnicodeDecodeError:
        raise CodecError(f'{what}: frame_id is not UTF-8') from None
    pos = end + (-(end - 4) % 4)
    if pos + 4 > len(buf):
        raise CodecError(f'{what}: truncated before the element count')
    (n,) = struct.unpack_from('<I', buf, pos)
    pos += 4
    if n:
        pos += -(pos - 4) % 8
    return sec + nsec * 1e-9, frame_id, n, pos


def encode_tracked_objects(frame: Frame) -> bytes:
    """Frame -> CDR bytes of a flash_msgs/TrackedObjects (vectorised)."""
    objs = np.asarray(frame.objects, dtype=OBJECT_DTYPE)
    ns = stamp_to_ns(frame.stamp)
    head = _header((ns // 1_000_000_000, ns % 1_000_000_000), frame.frame_id, objs.size)
    rec = np.zeros(objs.size, OBJECT_MSG_DTYPE)
    for name in OBJECT_MSG_DTYPE.names:
        rec[name] = objs[name]
    return head + rec.tobytes()[:max(objs.size * 48 - 3, 0)]


def decode_tracked_objects(raw: bytes | memoryview, *, stats: dict | None = None,
                           what: str = 'TrackedObjects') -> Frame:
    """CDR bytes of a flash_msgs/TrackedObjects -> Frame; CodecError if malformed; bad / repeated rows dropped."""
    from flash_ros.data.codec import _clean

    stamp, frame_id, n, pos = _read_header(raw, what)
    need = pos + n * 48 - 3 if n else pos
    if not need <= len(raw) <= need + 3:  # DDS pads a serialized message to a multiple of 4 bytes
        raise CodecError(f'{what}: {len(raw)} bytes for {n} objects, expected {need}')
    body = (bytes(raw[pos:need]) + b'\0' * 3) if n else b''
    rec = np.frombuffer(body, OBJECT_MSG_DTYPE, count=n)
    out = np.zeros(n, OBJECT_DTYPE)
    for name in OBJECT_MSG_DTYPE.names:
        out[name] = rec[name]
    out = _clean(out, out, 'id', stats)
    return Frame(stamp=stamp, objects=out, frame_id=frame_id)


def decode_predicted_agents(raw: bytes | memoryview, what: str = 'PredictedAgents') -> Predictions:
    """CDR bytes of a flash_msgs/PredictedAgents -> Predictions (the table rows, by id, goal, t)."""
    stamp, frame_id, n, pos = _read_header(raw, what)
    buf = memoryview(raw)
    tables = []
    for _ in range(n):
        if pos + 64 > len(buf):
            raise CodecError(f'{what}: truncated agent at byte {pos}')
        agent = np.frombuffer(buf[pos:pos + 64], AGENT_DTYPE)[0]
        pos += 64
        for _ in range(int(agent['n_modes'])):
            if pos + 28 > len(buf):
                raise CodecError(f'{what}: truncated mode at byte {pos}')
            (k,) = struct.unpack_from('<I', buf, pos + 24)
            size = 32 + 40 * k
            if k == 0 or pos + size > len(buf):
                raise CodecError(f'{what}: mode at byte {pos} has {k} points that do not fit')
            mode = np.frombuffer(buf[pos:pos + size], mode_dtype(k))[0]
            pos += size
            rows = np.zeros(k, PREDICTION_DTYPE)
            rows['id'], rows['goal'] = agent['id'], mode['goal_id']
            rows['goal_type'], rows['probability'] = mode['goal_type'], mode['probability']
            for name in POINT_DTYPE.names:
                rows[name] = mode['points'][name]
            tables.append(rows)
    if not pos <= len(buf) <= pos + 3:  # DDS pads a serialized message to a multiple of 4 bytes
        raise CodecError(f'{what}: {len(buf) - pos} bytes after the last agent')
    table = np.concatenate(tables) if tables else np.zeros(0, PREDICTION_DTYPE)
    table = table[np.lexsort((table['t'], table['goal'], table['id']))]
    return Predictions(stamp=stamp, table=table, frame_id=frame_id)
