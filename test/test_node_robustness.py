"""The installed node survives bad input over real DDS: it answers every valid frame and counts what it rejected.

One node process (site i80) gets, in lock step (each message is sent after the previous one
was processed), real I-80 frames from ../shared/ngsim interleaved with: NaN / inf rows,
a missing field, an integer field sent as float, an unknown PointField datatype, a data
length that disagrees with the header, bytes that are no PointCloud2 at all, an empty frame,
duplicated ids, 5 000 objects, time going backwards and a 10 s gap. The probe records the
predictions topic and the latched counters; the node must still be alive and exit 0 on SIGTERM.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from node_support import NodeProcess, Probe

from flash_ros.data import ngsim
from flash_ros.frame import Frame
from flash_ros.ros import codec, markers
from flash_ros.ros.node import header_stamp

pytestmark = pytest.mark.ros

I80_SCENE = 'i80/i80_0400-0415_scene_200veh_10s.csv.gz'


@dataclass
class Case:
    name: str
    raw: bytes
    valid: bool
    ids: np.ndarray | None = None  # ids the answer may contain (valid frames)


def _raw(table: np.ndarray, stamp: float, mutate=None) -> bytes:
    msg = codec.table_msg(table, stamp)
    if mutate is not None:
        mutate(msg)
    return codec.serialize(msg, codec.POINTCLOUD2)


def _without(table: np.ndarray, name: str) -> np.ndarray:
    keep = [n for n in table.dtype.names if n != name]
    out = np.zeros(table.size, np.dtype([(n, table.dtype[n]) for n in keep]))
    for n in keep:
        out[n] = table[n]
    return out


def _retyped(table: np.ndarray, name: str, dtype: str) -> np.ndarray:
    out = np.zeros(table.size, np.dtype([(n, dtype if n == name else table.dtype[n]) for n in table.dtype.names]))
    for n in table.dtype.names:
        out[n] = table[n]
    return out


def _cases(shared_ngsim: Path) -> list[Case]:
    tracks = ngsim.read_ngsim(shared_ngsim / I80_SCENE, site='i80')
    frames = list(ngsim.frames(tracks.rows))
    cases: list[Case] = []
    t = frames[0].stamp

    def valid(name: str, objects: np.ndarray, stamp: float, ids=None) -> None:
        cases.append(Case(name, codec.encode_objects(Frame(stamp, objects)), True,
                          objects['id'] if ids is None else ids))

    for k in range(5):  # some history first
        valid(f'real frame {k}', frames[k].objects, frames[k].stamp)
    t = frames[4].stamp
    obj = frames[5].objects.copy()
    obj['x'][0], obj['vx'][1], obj['yaw'][2] = np.nan, np.inf, -np.inf
    t += 0.1
    valid('nan and inf rows', obj, t, ids=obj['id'][3:])
    t += 0.1
    cases.append(Case('missing field yaw', _raw(_without(frames[6].objects, 'yaw'), t), False))
    cases.append(Case('float id', _raw(_retyped(frames[6].objects, 'id', '<f4'), t), False))

    def bad_datatype(msg):
        msg.fields[1].datatype = 42

    cases.append(Case('unknown datatype', _raw(frames[6].objects, t, bad_datatype), False))

    def short_data(msg):
        msg.width += 1
        msg.row_step += msg.point_step

    cases.append(Case('width disagrees with data', _raw(frames[6].objects, t, short_data), False))
    cases.append(Case('not a PointCloud2', b'\x00\x01\x00\x00' + bytes(range(7)), False))
    valid('real frame 6', frames[6].objects, t)
    t += 0.1
    valid('empty frame', frames[7].objects[:0], t)
    t += 0.1
    dup = np.concatenate([frames[8].objects, frames[8].objects[:10]])
    valid('duplicated ids', dup, t, ids=frames[8].objects['id'])
    t += 0.1
    copies = 5000 // frames[9].objects.size
    big = np.tile(frames[9].objects, copies)
    big['id'] = np.arange(big.size, dtype=np.uint32) + 1
    big['x'] += np.repeat(np.arange(copies, dtype=np.float32) * 0.37, frames[9].objects.size)
    assert big.size == 5000
    valid('5000 objects', big, t)
    t += 0.1
    valid('real frame 10', frames[10].objects, t)
    valid('time going backwards', frames[11].objects, t - 5.0)
    valid('real frame 12', frames[12].objects, t + 0.1)
    valid('after a 10 s gap', frames[13].objects, t + 10.1)
    valid('real frame 14', frames[14].objects, t + 10.2)
    return cases


@pytest.fixture(scope='module')
def session(shared_ngsim, tmp_path_factory):
    cases = _cases(shared_ngsim)
    node = NodeProcess(tmp_path_factory.mktemp('robust'), '-p', 'site:=i80')
    probe = None
    try:
        node.wait_ready()
        probe = Probe(markers=True)
        probe.wait_connected()
        for case in cases:
            probe.send(case.raw, timeout=180.0)
        n_valid = sum(c.valid for c in cases)
        probe.wait_for(lambda: len(probe.predictions) >= n_valid, 30.0, 'all predictions')
        # in lock step no frame ever waits, so every answer also gets its MarkerArray
        probe.wait_for(lambda: len(probe.markers) >= n_valid, 60.0, 'all marker arrays')
        yield cases, node, probe
    finally:
        if probe is not None:
            probe.close()
        node.close()


def test_node_answers_every_valid_frame_in_order(session):
    cases, node, probe = session
    valid = [c for c in cases if c.valid]
    assert len(probe.predictions) == len(valid)
    for case, raw in zip(valid, probe.predictions, strict=True):
        assert header_stamp(raw) == header_stamp(case.raw), case.name
        pred = codec.decode_predictions(raw)
        assert pred.frame_id == 'map'
        got = np.unique(pred.table['id'])
        assert np.isin(got, case.ids).all(), f'{case.name}: predicted ids that were not valid input'
        if case.ids.size:
            assert got.size > 0, f'{case.name}: no prediction for {case.ids.size} valid objects'
        else:
            assert pred.table.size == 0
        assert np.isfinite(pred.table['x']).all() and np.isfinite(pred.table['y']).all(), case.name


def test_node_publishes_markers_of_each_answer(session):
    cases, node, probe = session
    assert len(probe.markers) == len(probe.predictions)
    for raw_markers, raw_pred in zip(probe.markers, probe.predictions, strict=True):
        msg = markers.decode_markers(raw_markers)
        pred = codec.decode_predictions(raw_pred)
        assert msg.markers[0].action == markers.DELETEALL
        stamp = header_stamp(raw_pred)
        assert all((m.header.stamp.sec, m.header.stamp.nanosec) == stamp for m in msg.markers)
        labels = sorted(int(m.text) for m in msg.markers if m.ns == markers.NS_LABEL)
        assert labels == np.unique(pred.table['id']).tolist()
        n_pairs = np.unique(pred.table['id'].astype(np.uint64) << np.uint64(32) | pred.table['goal']).size
        assert sum(m.ns == markers.NS_TRAJECTORY for m in msg.markers) == n_pairs


def test_node_counts_rejections(session):
    cases, node, probe = session
    c = probe.counters
    n_bad = sum(not k.valid for k in cases)
    assert c['received'] == len(cases)
    assert c['answered'] == len(cases) - n_bad
    assert c['rejected'] == c['rejected_decode'] == n_bad
    assert c['rejected_predict'] == 0
    assert c['rows_nonfinite'] == 3
    assert c['rows_duplicate'] == 10
    assert c['time_backwards'] == 1
    assert c['dropped_queue'] == 0
    assert 'rejected' in c['last_error']


def test_node_still_alive_and_exits_zero(session):
    cases, node, probe = session
    assert node.alive(), node.log()
    log = node.log()
    assert 'Traceback' not in log, log
    assert 'missing required field(s) yaw' in log
    assert node.signal(signal.SIGTERM, timeout=2.0) == 0, node.log()
