"""Predictions -> visualization_msgs/MarkerArray as CDR bytes, for RViz and Foxglove.

What a viewer shows, per agent: one line strip per goal trajectory whose alpha is the
goal's probability (the likely manoeuvre stands out, unlikely ones fade), the 95 %
position ellipse of the most likely goal's covariance at 1, 2, 3, 4 and 5 s (alpha =
that goal's probability), and the agent id as text. The array starts with a DELETEALL
marker so every message replaces the previous picture: agents that left never linger,
and marker ids simply count up within one message.

Why a vectorised CDR writer rather than rosbags message objects: with 150 agents the
array has about 1 400 markers and 40 000 points (1 MB). rosbags' `serialize_cdr` alone
took 170 ms per message on this 2-core machine, before building the dataclasses, far
above the 100 ms cycle; this writer takes 18 ms (benchmarks/bench_node_markers.py, figures
in docs/BENCHMARKS.md). The geometry is computed vectorised with numpy; markers of one
shape are laid out from cached per-alignment templates (their layout derived from the message
definition by flash_ros.ros.cdr) and their ids, colours, points and
texts are scattered in with strided numpy views. The output is standard little-endian CDR
of the Jazzy message definition: the tests read it back with the rosbags typestore
deserializer and check that rosbags re-serializes the decoded message to the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rosbags.typesys import Stores, get_typestore

from flash_ros.frame import GoalType, Predictions
from flash_ros.ros import cdr

_TS = get_typestore(Stores.ROS2_JAZZY)

MARKER_ARRAY_TYPE = 'visualization_msgs/msg/MarkerArray'
MARKER_TYPE = 'visualization_msgs/msg/Marker'

# visualization_msgs/msg/Marker constants, from the message definition
_MARKER = _TS.types['visualization_msgs/msg/Marker']
LINE_STRIP, TEXT_VIEW_FACING = _MARKER.LINE_STRIP, _MARKER.TEXT_VIEW_FACING
ADD, DELETEALL = _MARKER.ADD, _MARKER.DELETEALL

#: Namespaces of the three kinds of marker (RViz can toggle each).
NS_TRAJECTORY = 'trajectory'
NS_COVARIANCE = 'covariance'
NS_LABEL = 'agent_id'

#: Horizons [s] at which covariance ellipses are drawn.
ELLIPSE_TIMES = (1, 2, 3, 4, 5)
#: Scale of the 1-sigma ellipse that encloses 95 % of a 2-D Gaussian: sqrt(chi2_2(0.95)).
ELLIPSE_SCALE = float(np.sqrt(-2.0 * np.log(0.05)))
#: Segments of one ellipse outline (the strip has one more point, closing it).
ELLIPSE_SEGMENTS = 16
#: Trajectory points are drawn every this many seconds (plus the last point).
STRIP_STEP = 0.2

#: RGB per goal type, readable on dark and light backgrounds.
GOAL_COLOURS = {
    GoalType.FOLLOW_LANE: (0.12, 0.47, 0.71),
    GoalType.FOLLOW_OFFSET: (0.17, 0.63, 0.17),
    GoalType.CHANGE_LEFT: (1.00, 0.50, 0.05),
    GoalType.CHANGE_RIGHT: (0.84, 0.15, 0.16),
    GoalType.ENTER: (0.58, 0.40, 0.74),
    GoalType.EXIT: (0.55, 0.34, 0.29),
}
UNKNOWN_COLOUR = (0.5, 0.5, 0.5)
_PALETTE = np.array([GOAL_COLOURS.get(g, UNKNOWN_COLOUR) for g in range(256)], dtype=np.float32)


@dataclass(frozen=True)
class MarkerStyle:
    """Line widths and text size in metres."""

    line_width: float = 0.3
    ellipse_width: float = 0.1
    text_size: float = 2.0
    text_height: float = 2.5  # z of the id label above the road


def stamp_parts(stamp: float) -> tuple[int, int]:
    """Float seconds -> (sec, nanosec) with nanosec in [0, 1e9)."""
    sec = int(np.floor(stamp))
    nanosec = int(round((stamp - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return sec, nanosec


@dataclass(frozen=True)
class _Template:
    """Bytes of one marker at a given start alignment, and where its variable fields sit."""

    data: bytes
    ident: int  # offset of the int32 id
    position: int  # offset of pose.position (3 float64)
    colour: int  # offset of the colour (4 float32)
    points: int  # offset of the first point (n x 3 float64)
    text: int  # offset of the text characters (length fixed by the template)


def _marker_template(start: int, stamp: tuple[int, int], frame_id: str, ns: str, kind: int, action: int,
                     n_points: int, scale: tuple, text: str) -> _Template:
    """A visualization_msgs/Marker with placeholder id, position, colour and points, as CDR bytes.

    The layout comes from the message definition (flash_ros.ros.cdr on the Jazzy typestore).
    CDR padding depends on the offset (mod 8) at which the marker starts, so a template is made
    per start alignment; `encode_markers` copies it and patches the fields.
    """
    frame, name, chars = frame_id.encode(), ns.encode(), text.encode()
    lengths = {'header.frame_id': len(frame), 'ns': len(name), 'points': n_points, 'colors': 0,
               'texture_resource': 0, 'texture.header.frame_id': len(frame), 'texture.format': 0, 'texture.data': 0,
               'uv_coordinates': 0, 'text': len(chars), 'mesh_resource': 0, 'mesh_file.filename': 0,
               'mesh_file.data': 0}
    dt = cdr.record_dtype(_TS, MARKER_TYPE, phase=start, lengths=lengths)
    rec = np.zeros(1, dt)
    cdr.fill_counts(rec)
    for header in (rec['header'], rec['texture']['header']):  # the texture: an empty CompressedImage
        header['stamp']['sec'], header['stamp']['nanosec'] = stamp
        header['frame_id'] = frame
    rec['ns'], rec['text'] = name, chars
    rec['type'], rec['action'] = kind, action
    rec['pose']['orientation']['w'] = 1.0  # identity orientation
    rec['scale']['x'], rec['scale']['y'], rec['scale']['z'] = scale
    # lifetime 0 = forever (the next message's DELETEALL removes it); no per-vertex colours
    return _Template(rec.tobytes(), cdr.offset_of(dt, 'id'), cdr.offset_of(dt, 'pose.position'),
                     cdr.offset_of(dt, 'color'), cdr.offset_of(dt, 'points') if n_points else
                     cdr.offset_of(dt, '#points') + 4, cdr.offset_of(dt, 'text'))


class _MarkerWriter:
    """Builds a MarkerArray from runs of markers of one shape, vectorised with numpy.

    A run shares namespace, type, action, scale, number of points and text length; only
    the id, colour, position, points and text differ. CDR padding depends on where a
    marker starts (mod 8), so the start of each marker in the run is found from the
    template sizes (a cycle of at most 8), the templates are concatenated, and the
    varying fields are scattered in at their byte offsets.
    """

    def __init__(self, stamp: tuple[int, int], frame_id: str, count: int) -> None:
        self.stamp, self.frame_id = stamp, frame_id
        head = np.zeros(1, cdr.record_dtype(_TS, MARKER_ARRAY_TYPE, lengths={'markers': 0}))
        head['#markers'] = count
        self.parts = [np.frombuffer(cdr.ENCAPSULATION + head.tobytes(), np.uint8)]
        self.offset = 4  # payload bytes so far (alignment is relative to the payload)
        self.cache: dict[tuple, _Template] = {}

    def _template(self, spec: tuple, start: int) -> _Template:
        tpl = self.cache.get((spec, start))
        if tpl is None:
            ns, kind, action, n_points, scale, text_len = spec
            tpl = self.cache[(spec, start)] = _marker_template(start, self.stamp, self.frame_id, ns, kind, action,
                                                               n_points, scale, ' ' * text_len)
        return tpl

    def _starts(self, spec: tuple, n: int) -> tuple[np.ndarray, int, list[int]]:
        """Start alignment of each of n markers: a head, then a cycle of start alignments (at most 8)."""
        seq: list[int] = []
        seen: dict[int, int] = {}
        o = self.offset % 8
        while o not in seen and len(seq) < n:
            seen[o] = len(seq)
            seq.append(o)
            o = (o + len(self._template(spec, o).data)) % 8
        if len(seq) >= n:
            return np.array(seq[:n], dtype=np.int64), n, []
        head, cycle = seq[:seen[o]], seq[seen[o]:]
        reps = -(-(n - len(head)) // len(cycle))
        return np.array(head + cycle * reps, dtype=np.int64)[:n], len(head), cycle

    def add_run(self, ns: str, kind: int, action: int, ident: np.ndarray, colour: np.ndarray, scale: tuple,
                points: np.ndarray | None = None, position: np.ndarray | None = None,
                texts: list[str] | None = None) -> None:
        """Append len(ident) markers; colour (n, 4), points (n, P, 3), position (n, 3), texts of one byte length."""
        n = len(ident)
        if n == 0:
            return
        encoded = [t.encode() for t in texts] if texts else None
        spec = (ns, kind, action, 0 if points is None else points.shape[1], tuple(float(v) for v in scale),
                len(encoded[0]) if encoded else 0)
        starts, head, cycle = self._starts(spec, n)
        tpls = {o: self._template(spec, o) for o in np.unique(starts).tolist()}
        table = np.zeros((8, 6), dtype=np.int64)  # per start: size, ident, position, colour, points, text
        for o, t in tpls.items():
            table[o] = (len(t.data), t.ident, t.position, t.colour, t.points, t.text)
        row = table[starts]
        rel = np.r_[0, np.cumsum(row[:, 0])[:-1]]
        data = {o: t.data for o, t in tpls.items()}
        chunk = np.frombuffer(b''.join([data[o] for o in starts.tolist()]), np.uint8).copy()
        period = int(table[cycle, 0].sum()) if cycle else 0

        def put(column: int, values: np.ndarray) -> None:
            # the head by fancy indexing; the markers of one cycle phase are evenly spaced: a strided view
            width = values.shape[1]
            if head:
                chunk[(rel[:head] + row[:head, column])[:, None] + np.arange(width)] = values[:head]
            for j in range(len(cycle)):
                k = head + j
                if k >= n:
                    break
                m = len(range(k, n, len(cycle)))
                first = int(rel[k] + row[k, column])
                view = np.lib.stride_tricks.as_strided(chunk[first:], shape=(m, width), strides=(period, 1))
                view[:] = values[k::len(cycle)]

        put(1, np.ascontiguousarray(ident, dtype='<i4').view(np.uint8).reshape(n, 4))
        put(3, np.ascontiguousarray(colour, dtype='<f4').view(np.uint8).reshape(n, 16))
        if position is not None:
            put(2, np.ascontiguousarray(position, dtype='<f8').view(np.uint8).reshape(n, 24))
        if points is not None and points.shape[1]:
            put(4, np.ascontiguousarray(points, dtype='<f8').view(np.uint8).reshape(n, -1))
        if encoded and spec[5]:
            put(5, np.frombuffer(b''.join(encoded), np.uint8).reshape(n, spec[5]))
        self.parts.append(chunk)
        self.offset += chunk.size

    def bytes(self) -> bytes:
        return np.concatenate(self.parts).tobytes()


def _runs(lengths: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) of the runs of equal consecutive values."""
    b = _group_bounds(lengths).tolist()
    return list(zip(b[:-1], b[1:], strict=True))


def _on_grid(t: np.ndarray, step: float) -> np.ndarray:
    """True where t is a multiple of `step` (to a millisecond: t is float32 on the wire)."""
    k = t.astype(np.float64) / step
    return np.abs(k - np.round(k)) * step < 1e-3


def _group_bounds(keys: np.ndarray) -> np.ndarray:
    """[start_0, start_1, ..., n] of the runs of equal consecutive keys (rows are sorted)."""
    if keys.size == 0:
        return np.zeros(1, dtype=np.int64)
    return np.r_[np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]]), keys.size]


def ellipse_outlines(cov_xx: np.ndarray, cov_xy: np.ndarray, cov_yy: np.ndarray,
                     segments: int = ELLIPSE_SEGMENTS, scale: float = ELLIPSE_SCALE) -> np.ndarray:
    """Closed outlines (n, segments + 1, 2) of the ellipses x^T C^-1 x = scale^2, centred at 0.

    Maps the unit circle through the closed-form Cholesky factor L of each 2x2 C
    (C = L L^T, so x = L u has x^T C^-1 x = u^T u), vectorised over all ellipses.
    Non-finite or negative entries are treated as zero and a singular C draws as a
    line or a point instead of failing.
    """
    a = np.nan_to_num(np.asarray(cov_xx, np.float64), nan=0.0, posinf=0.0, neginf=0.0).clip(0.0, None)
    b = np.nan_to_num(np.asarray(cov_xy, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    c = np.nan_to_num(np.asarray(cov_yy, np.float64), nan=0.0, posinf=0.0, neginf=0.0).clip(0.0, None)
    l11 = np.sqrt(a)
    l21 = np.divide(b, l11, out=np.zeros_like(b), where=l11 > 0.0)
    l22 = np.sqrt(np.clip(c - l21 * l21, 0.0, None))
    angle = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    cos, sin = scale * np.cos(angle), scale * np.sin(angle)
    x = l11[:, None] * cos
    y = l21[:, None] * cos + l22[:, None] * sin
    return np.stack([x, y], -1)


def encode_markers(pred: Predictions, stamp: tuple[int, int] | None = None,
                   style: MarkerStyle = MarkerStyle()) -> bytes:
    """CDR bytes of the MarkerArray of one Predictions (see the module doc for the picture).

    `stamp` (sec, nanosec) overrides `pred.stamp`, so the node can echo the input's
    header exactly (a float64 epoch stamp is only good to about 0.2 microseconds).
    """
    stamp = stamp if stamp is not None else stamp_parts(pred.stamp)
    frame_id = pred.frame_id
    table, key = _sorted(pred.table)
    prob = np.clip(np.nan_to_num(table['probability'].astype(np.float64), nan=0.0), 0.0, 1.0)
    rgb = _PALETTE[table['goal_type']]
    goal_bounds = _group_bounds(key)

    # trajectories: the rows on the STRIP_STEP grid and the last row of each (id, goal)
    last = np.zeros(table.size, dtype=bool)
    last[goal_bounds[1:] - 1] = True
    on_strip = _on_grid(table['t'], STRIP_STEP) | last
    strip_rows = np.flatnonzero(on_strip)
    strip_bounds = _group_bounds(key[strip_rows])
    strip_xyz = np.zeros((strip_rows.size, 3))
    strip_xyz[:, 0], strip_xyz[:, 1] = table['x'][strip_rows], table['y'][strip_rows]

    # ellipses: the most likely goal of each agent (highest probability, then lowest goal id) at 1..5 s
    best = _most_likely_mask(table, prob, goal_bounds)
    k_time = np.round(table['t'].astype(np.float64)).astype(np.int64)
    at = best & _on_grid(table['t'], 1.0) & np.isin(k_time, ELLIPSE_TIMES)
    ell = table[at]
    outline = ellipse_outlines(ell['cov_xx'], ell['cov_xy'], ell['cov_yy'])
    ell_xyz = np.zeros(outline.shape[:2] + (3,))
    ell_xyz[..., :2] = outline + np.stack([ell['x'], ell['y']], -1).astype(np.float64)[:, None, :]
    ell_colour = np.concatenate([rgb[at], prob[at, None]], 1)

    # labels: the agent id at its first predicted point
    agent_bounds = _group_bounds(table['id'])
    first = agent_bounds[:-1]
    ids = table['id'][first].tolist()
    label_x, label_y = table['x'][first].astype(np.float64), table['y'][first].astype(np.float64)

    n_strips, n_ell, n_labels = len(strip_bounds) - 1, ell.size, len(ids)
    mw = _MarkerWriter(stamp, frame_id, 1 + n_strips + n_ell + n_labels)
    mw.add_run('', LINE_STRIP, DELETEALL, np.zeros(1), np.zeros((1, 4)), (1.0, 1.0, 1.0))
    ident = 1
    strip_starts, strip_len = strip_bounds[:-1], np.diff(strip_bounds)
    strip_colour = np.concatenate([rgb[strip_rows], prob[strip_rows, None]], 1)[strip_starts]
    for a, b in _runs(strip_len):  # usually one run: every trajectory has the same number of points
        pts = strip_xyz[strip_starts[a]:strip_starts[b - 1] + strip_len[a]].reshape(b - a, strip_len[a], 3)
        mw.add_run(NS_TRAJECTORY, LINE_STRIP, ADD, np.arange(ident, ident + b - a), strip_colour[a:b],
                   (style.line_width, 0.0, 0.0), points=pts)
        ident += b - a
    mw.add_run(NS_COVARIANCE, LINE_STRIP, ADD, np.arange(ident, ident + n_ell), ell_colour,
               (style.ellipse_width, 0.0, 0.0), points=ell_xyz)
    ident += n_ell
    texts = [str(i) for i in ids]
    position = np.stack([label_x, label_y, np.full(n_labels, style.text_height)], 1)
    white = np.ones((n_labels, 4))
    for a, b in _runs(np.array([len(t) for t in texts], dtype=np.int64)):
        mw.add_run(NS_LABEL, TEXT_VIEW_FACING, ADD, np.arange(ident + a, ident + b), white[a:b],
                   (0.0, 0.0, style.text_size), position=position[a:b], texts=texts[a:b])
    return mw.bytes()


def _sorted(table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(table in (id, goal, t) order, its (id, goal) key); the Predictions contract promises the order: check first."""
    key = table['id'].astype(np.uint64) << np.uint64(32) | table['goal'].astype(np.uint64)
    if table.size < 2:
        return table, key
    t = table['t']
    same = key[1:] == key[:-1]
    if ((key[1:] > key[:-1]) | (same & (t[1:] >= t[:-1]))).all():
        return table, key
    order = np.lexsort((t, key))
    return table[order], key[order]


def _most_likely_mask(table: np.ndarray, prob: np.ndarray, goal_bounds: np.ndarray) -> np.ndarray:
    """Rows of each agent's most probable goal (ties: lowest goal id); `table` sorted by (id, goal, t)."""
    if table.size == 0:
        return np.zeros(0, dtype=bool)
    starts = goal_bounds[:-1]
    goal_prob, goal_agent, goal_id = prob[starts], table['id'][starts], table['goal'][starts]
    order = np.lexsort((goal_id, -goal_prob, goal_agent))  # per agent: best goal first
    first = np.r_[True, goal_agent[order][1:] != goal_agent[order][:-1]]
    chosen = np.zeros(starts.size, dtype=bool)
    chosen[order[first]] = True
    return np.repeat(chosen, np.diff(goal_bounds))


def decode_markers(raw: bytes):
    """The rosbags MarkerArray of CDR bytes (tests and tools read published markers back)."""
    return _TS.deserialize_cdr(raw, MARKER_ARRAY_TYPE)


def reserialize(msg) -> bytes:
    """rosbags' own CDR of a decoded MarkerArray: equal to our bytes iff our writer is canonical."""
    return bytes(_TS.serialize_cdr(msg, MARKER_ARRAY_TYPE))
