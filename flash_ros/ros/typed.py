"""flash_msgs/PredictedAgents: the node's typed output, written as CDR straight from the prediction table.

Why not rclpy message objects: a frame of 150 agents has about 900 modes of 50 points each,
and building that many rclpy message objects costs tens of milliseconds. The CDR layout of
every record (agent block, mode with k points, tracked object) is derived from the package's
own .msg files (flash_ros.ros.cdr, flash_ros.ros.interfaces): the agent blocks and the modes'
headers are numpy record arrays filled by vectorised field assignments, and one compiled pass
(`_place`) writes them and every point, straight from the table's rows, into the message's
buffer. Checked against rclpy's deserializer (test_node_typed.py).

Message design (interfaces/flash_msgs/msg, docs/node.md): per agent its state and one mode
per goal, most probable first; each mode has goal type, goal id, destination lane, posterior,
time step and one point per output step with x, y (float64), yaw, speed, the 2x2 position
covariance and t. A planner reads `modes[0]`, a safety layer every mode.
"""

from __future__ import annotations

import sys
from functools import lru_cache

import numpy as np

from flash_ros.frame import OBJECT_DTYPE, PREDICTION_DTYPE, AgentState, Frame, Predictions
from flash_ros.jit import njit
from flash_ros.ros import cdr
from flash_ros.ros.codec import CodecError, stamp_to_ns

PKG = 'flash_msgs'
PREDICTED_AGENTS = f'{PKG}/msg/PredictedAgents'
PREDICTED_AGENT = f'{PKG}/msg/PredictedAgent'
PREDICTED_MODE = f'{PKG}/msg/PredictedMode'
TRAJECTORY_POINT = f'{PKG}/msg/TrajectoryPoint'
TRACKED_OBJECTS = f'{PKG}/msg/TrackedObjects'
TRACKED_OBJECT = f'{PKG}/msg/TrackedObject'
#: Goal id of the constant-velocity mode (predictor.CV_GOAL_ID, PredictedMode.CONSTANT_VELOCITY_GOAL).
CV_GOAL = 0xFFFFFFFF
#: OBJECT_DTYPE field -> flash_msgs/TrackedObject field (the same name where not listed).
_OBJECT_FIELDS = {'class': 'object_class'}
#: AgentState field -> source (state: AgentState attribute; objects: the frame's row).
_STATE_FROM_STATE = {'x': 'x', 'y': 'y', 'speed': 'speed', 'accel': 'accel', 'length': 'length', 'width': 'width',
                     'id': 'id', 'lane': 'lane', 'object_class': 'cls'}
_STATE_FROM_OBJECTS = ('z', 'yaw', 'vx', 'vy')


def register(typestore) -> None:
    """Add the flash_msgs types to a rosbags typestore, from the package's .msg files (idempotent)."""
    from flash_ros.ros import interfaces

    interfaces.register(typestore, PKG)


def msg_folder():
    """The flash_msgs .msg files: the installed package (ament index), else this source checkout's interfaces/."""
    from flash_ros.ros import interfaces

    return interfaces.msg_folder(PKG)


@lru_cache(maxsize=1)
def _store():
    from flash_ros.ros import codec

    register(codec.TYPESTORE)
    return codec.TYPESTORE


def point_dtype() -> np.dtype:
    """TrajectoryPoint in CDR from an 8-aligned start (from the .msg file)."""
    return cdr.record_dtype(_store(), TRAJECTORY_POINT)


def agent_dtype() -> np.dtype:
    """PredictedAgent's state plus the mode count (`#modes`), from an 8-aligned start."""
    return _block(PREDICTED_AGENT, {'modes': 0})


def mode_dtype(k: int) -> np.dtype:
    """PredictedMode with k >= 1 points, from an 8-aligned start."""
    if k < 1:
        raise ValueError(f'a mode needs at least one point, got {k}')
    return _block(PREDICTED_MODE, {'points': k})


@lru_cache(maxsize=256)
def _mode_head(k: int) -> np.dtype:
    """PredictedMode's fields before its points (up to and with the point count); its itemsize is where the
    points start."""
    dt = mode_dtype(k)
    names = [n for n in dt.names if n != 'points']
    at = dt.fields['points'][1]
    if at % 8 or dt.itemsize != at + k * point_dtype().itemsize:  # `_place` writes the header as 8-byte words
        raise cdr.LayoutError(f'{PREDICTED_MODE}: not a header of 8-byte words followed by {k} points')
    return np.dtype({'names': names, 'formats': [dt.fields[n][0] for n in names],
                     'offsets': [dt.fields[n][1] for n in names], 'itemsize': at})


#: 8-byte words of a point before its last one (cov_yy, t): x, y, (yaw, speed), (cov_xx, cov_xy); `_point_layout`
#: checks it
POINT_HEAD_WORDS = 4


@njit
def _place(words, agents, agent_at, heads, mode_at, src_words, src_tail, src_t, order, k):
    """Write the message body as 8-byte words (`words[w]` = bytes 8w .. 8w + 7 from the CDR origin, so every
    8-aligned field is one aligned word): agent blocks and mode headers (uint64 rows) at their word offsets,
    then the points of mode j from pair order[j] of the table: each point's x .. cov_xy as `src_words`
    (POINT_HEAD_WORDS words, a constant trip count: unrolled), then one word of its cov_yy (`src_tail`) and t
    (from the first pair's row: every pair has the same times), little-endian."""
    for a in range(agents.shape[0]):
        for b in range(agents.shape[1]):
            words[agent_at[a] + b] = agents[a, b]
    psize = POINT_HEAD_WORDS + 1
    high = np.uint64(32)
    for j in range(order.size):
        d0 = mode_at[j]
        for b in range(heads.shape[1]):
            words[d0 + b] = heads[j, b]
        d0 += heads.shape[1]
        r0 = order[j] * k
        for i in range(k):
            d, r = d0 + i * psize, r0 + i
            for b in range(POINT_HEAD_WORDS):
                words[d + b] = src_words[r, b]
            words[d + POINT_HEAD_WORDS] = np.uint64(src_tail[r]) | (np.uint64(src_t[i]) << high)


@lru_cache(maxsize=256)
def _block_cached(msgtype: str, lengths: tuple) -> np.dtype:
    dt = cdr.record_dtype(_store(), msgtype, lengths=dict(lengths))
    if dt.itemsize % 8:  # then the next agent or mode would start with another padding
        raise cdr.LayoutError(f'{msgtype}: {dt.itemsize} bytes from an 8-aligned start, not a multiple of 8; the '
                              'vectorised PredictedAgents writer needs every agent block and mode to keep 8-alignment')
    return dt


def _block(msgtype: str, lengths: dict) -> np.dtype:
    return _block_cached(msgtype, tuple(sorted(lengths.items())))


@lru_cache(maxsize=1)
def _point_layout() -> int:
    """How `_place` copies a point, checked: PREDICTION_DTYPE's x .. cov_yy and TrajectoryPoint's are the same
    bytes (one block per point instead of seven field copies), a point is that block then t, POINT_HEAD_WORDS
    words then (cov_yy, t) in one, and the host little-endian (as the CDR). Returns the block length in bytes."""
    pt = point_dtype()
    names = [n for n in pt.names if n != 't']
    x_src, x_dst = PREDICTION_DTYPE.fields['x'][1], pt.fields['x'][1]
    same = all(n in PREDICTION_DTYPE.names and PREDICTION_DTYPE.fields[n][0] == pt.fields[n][0]
               and PREDICTION_DTYPE.fields[n][1] - x_src == pt.fields[n][1] - x_dst for n in names)
    if not same:
        raise cdr.LayoutError('PREDICTION_DTYPE and flash_msgs/TrajectoryPoint are out of step (x .. cov_yy)')
    block = max(pt.fields[n][1] + pt.fields[n][0].itemsize for n in names) - x_dst
    # 8-byte words of x .. cov_yy from the point's start, then its last 4 bytes, then t: the whole point
    if not (x_dst == 0 and block == 8 * POINT_HEAD_WORDS + 4 and pt.fields['t'][1] == block
            and pt.itemsize == block + 4 and sys.byteorder == 'little'):
        raise cdr.LayoutError(f'{TRAJECTORY_POINT}: not x .. cov_yy ({8 * POINT_HEAD_WORDS + 4} bytes) from its '
                              f'start, then t, without gaps, on a little-endian host')
    return block


def destination_lane(goal_id: np.ndarray) -> np.ndarray:
    """Lane number a goal's route ends in (goal ids: lane number, +100 offset, +200 merge); -1 for CV."""
    gid = np.asarray(goal_id, dtype=np.int64)
    return np.where(gid == CV_GOAL, -1, gid % 100).astype(np.int32)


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
    """Indices of the (agent, goal) pairs of a (id, goal, t)-ordered table: by id, most probable first, then goal id
    (the table's own order: lexsort is stable)."""
    pair_rows = table.reshape(-1, k)[:, 0]
    return np.lexsort((-pair_rows['probability'].astype(np.float64), pair_rows['id']))


def _duration(seconds: float) -> tuple[int, int]:
    ns = int(round(seconds * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def encode_predicted_agents(pred: Predictions, state: AgentState, objects: np.ndarray, *, header_stamp: tuple[int, int],
                            steps: int, output_dt: float, fallback_off_map: bool = True) -> bytes:
    """CDR bytes of a flash_msgs/PredictedAgents for one answered frame.

    pred: the Predictor's table (rows by id, goal, t; `steps` rows per pair); state: the
    predictor's AgentState of the frame (sorted by id; speed, accel, lane); objects: the frame's
    OBJECT_DTYPE rows of the same agents (z, yaw, vx, vy as received); the header gets
    `header_stamp` (sec, nanosec) and `pred.frame_id`. `fallback_off_map`: a single CV mode
    means "off the map" (method flash); with method cv / da every agent has one, and off_map is false.
    """
    ts = _store()
    n = len(state)
    ids = np.asarray(state.id, dtype=np.uint32)
    agents = np.zeros(n, agent_dtype())
    st = agents['state']
    if n:
        objs = np.asarray(objects)
        order = np.argsort(objs['id'], kind='stable')
        pos = order[np.minimum(np.searchsorted(objs['id'], ids, sorter=order), objs.size - 1)]
        if not np.array_equal(objs['id'][pos], ids):
            raise ValueError('encode_predicted_agents: the state has ids that are not in the frame')
        for name, attr in _STATE_FROM_STATE.items():
            st[name] = ids if name == 'id' else getattr(state, attr)
        for name in _STATE_FROM_OBJECTS:  # field by field: numpy's gather of whole records is ~5x slower
            st[name] = objs[name][pos]
    head = cdr.header_record(ts, PREDICTED_AGENTS, stamp=header_stamp, frame_id=pred.frame_id, seq='agents', n=n)
    blocks = [cdr.ENCAPSULATION, head.tobytes()]
    if n:
        blocks.append(bytes(cdr.leading_pad(ts, PREDICTED_AGENT, head.itemsize, {'modes': 0})))
    table = np.asarray(pred.table)
    k = int(steps)
    m = table.size // k if table.size else 0
    if m == 0:
        blocks += [a.tobytes() for a in agents]
        return b''.join(blocks)
    table = np.ascontiguousarray(table, dtype=PREDICTION_DTYPE)
    order = mode_order(table, k)
    pair_rows = table.reshape(m, k)[:, 0]
    first = {name: pair_rows[name][order] for name in ('id', 'goal', 'goal_type', 'probability')}  # see above
    heads = np.zeros(m, _mode_head(k))
    heads['goal_type'] = first['goal_type']
    heads['goal_id'] = first['goal']
    heads['destination_lane'] = destination_lane(first['goal'])
    heads['probability'] = first['probability']
    heads['time_step']['sec'], heads['time_step']['nanosec'] = _duration(output_dt)
    heads['#points'] = k
    agent_of = np.searchsorted(ids, first['id'])
    counts = np.bincount(agent_of, minlength=n)
    agents['#modes'] = counts
    if fallback_off_map:
        off_map = (first['goal'] == CV_GOAL) & (counts[agent_of] == 1)
        st['off_map'][agent_of[off_map]] = 1
    # each agent's block goes in front of its modes (contiguous, agents in id order); the body is written as
    # 8-byte words of a buffer whose CDR origin (after the 4-byte encapsulation) is 8-aligned in memory
    prefix = b''.join(blocks)
    size, asize = mode_dtype(k).itemsize, agents.dtype.itemsize
    body_at = len(prefix) - 4  # the body's offset from the CDR origin (a multiple of 8)
    total = 4 + len(prefix) + n * asize + m * size  # 4 bytes ahead of the message: its CDR origin at raw[8]
    raw = np.empty((total + 7) // 8, np.uint64).view(np.uint8)[:total]  # 8-aligned: so is raw[8]
    buf = raw[4:]
    buf[:len(prefix)] = np.frombuffer(prefix, np.uint8)
    words = raw[8:].view(np.uint64)
    before = np.cumsum(counts) - counts  # modes ahead of agent a
    agent_at = (body_at + np.arange(n) * asize + before * size) // 8
    mode_at = (body_at + (agent_of + 1) * asize + np.arange(m) * size) // 8
    _place(words, agents.view(np.uint64).reshape(n, asize // 8), agent_at, heads.view(np.uint64).reshape(m, -1),
           mode_at, *_point_sources(table), order.astype(np.int64, copy=False), k)
    return buf.tobytes()


def _point_sources(table: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Views of a contiguous PREDICTION_DTYPE table's rows for `_place` (unaligned, no copy): x .. cov_yy as
    8-byte words, its last 4 bytes, and t."""
    row, x_at, t_at = PREDICTION_DTYPE.itemsize, PREDICTION_DTYPE.fields['x'][1], PREDICTION_DTYPE.fields['t'][1]
    block, n = _point_layout(), table.size
    flat = table.view(np.uint8).reshape(-1)
    return (np.ndarray((n, block // 8), np.uint64, flat, x_at, (row, 8)),
            np.ndarray((n,), np.uint32, flat, x_at + block - 4, (row,)),
            np.ndarray((n,), np.uint32, flat, t_at, (row,)))


def warm_kernels() -> None:
    """Compile or load `_place` with the argument types of a real frame (`make build` calls it with the predictor's
    `warm`, so that neither the first start nor the first frame compiles it; the node's `warm_io` runs it too)."""
    words, rows, at = np.zeros(8, np.uint64), np.zeros((1, 1), np.uint64), np.zeros(1, np.int64)
    _place(words, rows, at, rows, at, *_point_sources(np.zeros(2, PREDICTION_DTYPE)), np.zeros(0, np.int64), 1)


# --------------------------------------------------------------------------- tracked objects

def _object_dtypes(phase: int) -> tuple[np.dtype, np.dtype]:
    return cdr.sequence_dtypes(_store(), TRACKED_OBJECT, phase=phase)


def encode_tracked_objects(frame: Frame) -> bytes:
    """Frame -> CDR bytes of a flash_msgs/TrackedObjects (vectorised)."""
    objs = np.asarray(frame.objects, dtype=OBJECT_DTYPE)
    ns = stamp_to_ns(frame.stamp)
    head = cdr.header_record(_store(), TRACKED_OBJECTS, stamp=(ns // 1_000_000_000, ns % 1_000_000_000),
                             frame_id=frame.frame_id, seq='objects', n=objs.size)
    blocks = [cdr.ENCAPSULATION, head.tobytes()]
    if objs.size:
        first, rest = _object_dtypes(head.itemsize)
        for dt, sl in ((first, slice(0, 1)), (rest, slice(1, None))):
            rec = np.zeros(objs[sl].size, dt)
            for name in OBJECT_DTYPE.names:
                rec[_OBJECT_FIELDS.get(name, name)] = objs[sl][name]
            blocks.append(rec.tobytes())
    return b''.join(blocks)


def decode_tracked_objects(raw: bytes | memoryview, *, stats: dict | None = None,
                           what: str = 'TrackedObjects') -> Frame:
    """CDR bytes of a flash_msgs/TrackedObjects -> Frame; CodecError if malformed; bad / repeated rows dropped."""
    from flash_ros.ros.codec import _clean

    stamp, frame_id, n, pos = cdr.read_header(_store(), TRACKED_OBJECTS, raw, seq='objects', what=what)
    out = np.zeros(n, OBJECT_DTYPE)
    need = pos
    if n:
        first, rest = _object_dtypes(pos - 4)
        need = pos + first.itemsize + (n - 1) * rest.itemsize
        if not need <= len(raw) <= need + 3:  # DDS pads a serialized message to a multiple of 4 bytes
            raise CodecError(f'{what}: {len(raw)} bytes for {n} objects, expected {need}')
        head = np.frombuffer(raw, first, count=1, offset=pos)
        tail = np.frombuffer(raw, rest, count=n - 1, offset=pos + first.itemsize)
        for name in OBJECT_DTYPE.names:
            field_name = _OBJECT_FIELDS.get(name, name)
            out[name][:1], out[name][1:] = head[field_name], tail[field_name]
    elif not need <= len(raw) <= need + 3:
        raise CodecError(f'{what}: {len(raw)} bytes for {n} objects, expected {need}')
    out = _clean(out, out, 'id', stats)
    return Frame(stamp=stamp, objects=out, frame_id=frame_id)


def decode_predicted_agents(raw: bytes | memoryview, what: str = 'PredictedAgents') -> Predictions:
    """CDR bytes of a flash_msgs/PredictedAgents -> Predictions (the table rows, by id, goal, t)."""
    ts = _store()
    stamp, frame_id, n, pos = cdr.read_header(ts, PREDICTED_AGENTS, raw, seq='agents', what=what)
    buf = memoryview(raw).cast('B')
    if n:
        pos += cdr.leading_pad(ts, PREDICTED_AGENT, pos - 4, {'modes': 0})
    adt = agent_dtype()
    empty_mode = cdr.record_dtype(ts, PREDICTED_MODE, lengths={'points': 0})
    count_at = empty_mode.fields['#points'][1]
    pt_names = point_dtype().names
    tables = []
    for _ in range(n):
        if pos + adt.itemsize > len(buf):
            raise CodecError(f'{what}: truncated agent at byte {pos}')
        agent = np.frombuffer(buf, adt, count=1, offset=pos)[0]
        pos += adt.itemsize
        for _ in range(int(agent['#modes'])):
            if pos + empty_mode.itemsize > len(buf):
                raise CodecError(f'{what}: truncated mode at byte {pos}')
            k = int(np.frombuffer(buf, '<u4', count=1, offset=pos + count_at)[0])
            mdt = mode_dtype(k) if k else None
            if k == 0 or pos + mdt.itemsize > len(buf):
                raise CodecError(f'{what}: mode at byte {pos} has {k} points that do not fit')
            mode = np.frombuffer(buf, mdt, count=1, offset=pos)[0]
            pos += mdt.itemsize
            rows = np.zeros(k, PREDICTION_DTYPE)
            rows['id'], rows['goal'] = agent['state']['id'], mode['goal_id']
            rows['goal_type'], rows['probability'] = mode['goal_type'], mode['probability']
            for name in pt_names:
                rows[name] = mode['points'][name]
            tables.append(rows)
    if not pos <= len(buf) <= pos + 3:  # DDS pads a serialized message to a multiple of 4 bytes
        raise CodecError(f'{what}: {len(buf) - pos} bytes after the last agent')
    table = np.concatenate(tables) if tables else np.zeros(0, PREDICTION_DTYPE)
    table = table[np.lexsort((table['t'], table['goal'], table['id']))]
    return Predictions(stamp=stamp, table=table, frame_id=frame_id)
