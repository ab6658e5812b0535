"""The node's /diagnostics: a window of what happened in the last period, graded OK / WARN / ERROR.

`grade(window, cycle)` is pure (tested without DDS); the node fills a `Window` as frames go
through, and once a second publishes `statuses(...)` as a diagnostic_msgs/DiagnosticArray and
starts a new window. Thresholds (docs/node.md, "Diagnostics"):

| status | OK | WARN | ERROR |
|---|---|---|---|
| processing time (max of the window) | <= 50 % of the cycle | <= 100 % | > 100 % of the cycle |
| input age (max of the window) | <= AGE_WARN (0.2 s) | <= AGE_ERROR (1 s) | > 1 s (or no age known) |
| input | frames arrived | no frame in the window | - |
| rejected frames | none | some | every received frame |
| agents off the map (CV fallback) | <= 10 % of the agents | more | every agent (>= 1) |
| queue drops (input_queue: latest) | none | some | more than half of the frames |
| input rows (rejected by the decoder or the gates, by reason; fresh tracks) | none | some | every row |
| output guard (non-finite modes dropped, agents given the CV fallback) | none | some | - |

The cycle is the median spacing of the input stamps in the window (10 Hz = 0.1 s if unknown).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

OK, WARN, ERROR = 0, 1, 2
LEVEL_NAMES = {OK: 'OK', WARN: 'WARN', ERROR: 'ERROR'}
DEFAULT_CYCLE = 0.1
PROCESSING_WARN, PROCESSING_ERROR = 0.5, 1.0  # fractions of the cycle
AGE_WARN, AGE_ERROR = 0.2, 1.0  # s
OFF_MAP_WARN = 0.10  # fraction of agents
DROP_ERROR = 0.5  # fraction of the frames that arrived


@dataclass
class Window:
    """What the node saw since the last diagnostics message."""

    processing_ms: list[float] = field(default_factory=list)
    age_ms: list[float] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    arrived: int = 0  # messages that reached the node (queued or dropped)
    received: int = 0  # messages processed
    rejected: Counter = field(default_factory=Counter)  # reason -> frames
    dropped: int = 0  # frames dropped by the queue policy
    agents: int = 0  # agents predicted (sum over frames)
    off_map: int = 0  # of which off the map (CV fallback)
    rows: int = 0  # object rows received in answered frames
    rows_rejected: Counter = field(default_factory=Counter)  # reason -> rows dropped (decoder and gates)
    fresh_tracks: int = 0  # admitted rows that started a fresh track (impossible motion)
    modes_dropped: int = 0  # (agent, goal) pairs dropped by the output guard (non-finite)
    guarded: int = 0  # agents given the CV fallback by the output guard


@dataclass
class Status:
    name: str
    level: int
    message: str
    values: dict[str, str]


def _cycle(stamps: list[float]) -> float:
    if len(stamps) < 2:
        return DEFAULT_CYCLE
    d = np.diff(np.sort(np.asarray(stamps)))
    d = d[d > 0]
    return float(np.median(d)) if d.size else DEFAULT_CYCLE


def grade(w: Window) -> list[Status]:
    """The graded statuses of one window (see the module docstring for the thresholds)."""
    out = []
    cycle = _cycle(w.stamps)
    if w.processing_ms:
        worst = max(w.processing_ms) / 1e3
        frac = worst / cycle
        level = OK if frac <= PROCESSING_WARN else WARN if frac <= PROCESSING_ERROR else ERROR
        msg = f'max {worst * 1e3:.1f} ms = {frac:.0%} of the {cycle * 1e3:.0f} ms cycle'
        out.append(Status('processing time', level, msg, {
            'median_ms': f'{float(np.median(w.processing_ms)):.2f}', 'max_ms': f'{worst * 1e3:.2f}',
            'cycle_ms': f'{cycle * 1e3:.1f}', 'frames': str(len(w.processing_ms))}))
    else:
        out.append(Status('processing time', OK, 'no frame processed', {'frames': '0'}))
    if w.age_ms:
        worst = max(w.age_ms) / 1e3
        level = OK if worst <= AGE_WARN else WARN if worst <= AGE_ERROR else ERROR
        out.append(Status('input age', level, f'max {worst:.3f} s (node clock minus input stamp)', {
            'median_ms': f'{float(np.median(w.age_ms)):.1f}', 'max_ms': f'{worst * 1e3:.1f}'}))
    else:
        out.append(Status('input age', OK, 'no frame', {}))
    out.append(Status('input', OK if w.arrived else WARN, f'{w.arrived} frames arrived' if w.arrived
                      else 'no input in the last period', {'arrived': str(w.arrived)}))
    n_rej = sum(w.rejected.values())
    level = OK if n_rej == 0 else ERROR if n_rej >= w.received else WARN
    reasons = ', '.join(f'{k}: {v}' for k, v in sorted(w.rejected.items())) or 'none'
    out.append(Status('rejected frames', level, f'{n_rej} of {w.received} rejected ({reasons})',
                      {k: str(v) for k, v in sorted(w.rejected.items())} | {'received': str(w.received)}))
    if w.agents:
        frac = w.off_map / w.agents
        level = OK if frac <= OFF_MAP_WARN else ERROR if w.off_map == w.agents else WARN
        out.append(Status('agents off the map', level, f'{w.off_map} of {w.agents} agent-frames off the map '
                          f'(constant-velocity fallback)', {'off_map': str(w.off_map), 'agents': str(w.agents)}))
    else:
        out.append(Status('agents off the map', OK, 'no agents', {'off_map': '0', 'agents': '0'}))
    level = OK if w.dropped == 0 else ERROR if w.dropped > DROP_ERROR * max(w.arrived, 1) else WARN
    out.append(Status('queue drops', level, f'{w.dropped} of {w.arrived} frames dropped by input_queue',
                      {'dropped': str(w.dropped), 'arrived': str(w.arrived)}))
    n_rows = sum(w.rows_rejected.values())
    level = OK if n_rows == 0 and w.fresh_tracks == 0 else ERROR if w.rows and n_rows >= w.rows else WARN
    reasons = ', '.join(f'{k}: {v}' for k, v in sorted(w.rows_rejected.items()) if v) or 'none'
    out.append(Status('input rows', level, f'{n_rows} of {w.rows} object rows rejected ({reasons}), '
                      f'{w.fresh_tracks} fresh tracks', {k: str(v) for k, v in sorted(w.rows_rejected.items())}
                      | {'rows': str(w.rows), 'fresh_tracks': str(w.fresh_tracks)}))
    level = OK if w.modes_dropped == 0 and w.guarded == 0 else WARN
    out.append(Status('output guard', level, f'{w.modes_dropped} non-finite modes dropped, {w.guarded} agents given '
                      f'the constant-velocity fallback', {'modes_dropped': str(w.modes_dropped),
                                                          'guarded': str(w.guarded)}))
    return out


def diagnostic_array(statuses: list[Status], *, node_name: str, stamp):
    """rclpy diagnostic_msgs/DiagnosticArray of graded statuses (names `<node>: <status>`)."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    msg = DiagnosticArray()
    msg.header.stamp = stamp
    for s in statuses:
        msg.status.append(DiagnosticStatus(level=bytes([s.level]), name=f'{node_name}: {s.name}', message=s.message,
                                           hardware_id=node_name,
                                           values=[KeyValue(key=k, value=v) for k, v in s.values.items()]))
    return msg
