"""Bags: NGSIM -> bag -> decoded tables equal the reader's output; rosbags and mcap readers; no partial bags."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from flash_ros.cli import ngsim_to_bag
from flash_ros.data.ngsim import frames, read_ngsim
from flash_ros.data.protocol import split_of
from flash_ros.frame import OBJECT_DTYPE, Frame
from flash_ros.ros import bag as bagio

I80_SCENE = 'i80/i80_0400-0415_scene_200veh_10s.csv.gz'
US101_SUBSET = 'us101/us101_subset_0750am-0805am.csv.gz'


def mcap_tables(bag: Path, topic: str = '/objects') -> list[tuple[int, np.ndarray]]:
    """(log time, OBJECT_DTYPE table) of every message, read with the mcap package and its ROS 2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (path,) = bag.glob('*.mcap')
    out = []
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, _channel, message, msg in reader.iter_decoded_messages(topics=[topic]):
            assert schema.name == 'sensor_msgs/msg/PointCloud2'
            assert [f.name for f in msg.fields] == list(OBJECT_DTYPE.names)
            assert msg.point_step == OBJECT_DTYPE.itemsize and msg.height == 1
            out.append((message.log_time, np.frombuffer(bytes(msg.data), OBJECT_DTYPE)))
    return out


@pytest.fixture(scope='module')
def i80_bag(shared_ngsim, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('bags') / 'i80_scene'
    assert ngsim_to_bag.main(['--site', 'i80', '--no-progress', '-o', str(out), str(shared_ngsim / I80_SCENE)]) == 0
    return out


def test_real_i80_round_trip_rosbags_and_mcap(i80_bag, shared_ngsim):
    rows = read_ngsim(shared_ngsim / I80_SCENE, site='i80').rows
    expected = list(frames(rows))
    got = list(bagio.read_frames(i80_bag))
    assert len(got) == len(expected) == 101
    for e, g in zip(expected, got, strict=True):
        assert abs(e.stamp - g.stamp) < 1e-6
        assert np.array_equal(e.objects['id'], g.objects['id'])
        for k in ('x', 'y', 'yaw', 'vx', 'vy', 'length', 'width'):
            assert np.allclose(g.objects[k], e.objects[k], rtol=1e-6, atol=1e-4), k
    via_mcap = mcap_tables(i80_bag)
    assert len(via_mcap) == 101
    for (log_time, table), g in zip(via_mcap, got, strict=True):
        assert log_time == round(g.stamp * 1e6) * 1000
        assert np.array_equal(table, g.objects)


def test_metadata_splits_and_latched_qos(i80_bag, shared_ngsim):
    meta = bagio.read_metadata(i80_bag)
    assert meta['site'] == 'i80' and meta['split_filter'] == 'all'
    (rec,) = meta['recordings']
    # the scene keeps NGSIM's ids (up to 348); without --max-id the split uses the scene's largest id
    assert rec['max_vehicle_id'] == 348 and rec['rows'] == 20200
    ids = np.array(sorted(rec['split']['train'] + rec['split']['val'] + rec['split']['test']))
    assert ids.size == 200
    for name in ('train', 'val', 'test'):
        assert np.all(split_of(np.array(rec['split'][name]), 348) == name)
    assert {int(k): v for k, v in meta['split'].items()} == {v: n for n, ids in rec['split'].items() for v in ids}
    info = yaml.safe_load((i80_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles'][0]['durability']
           for t in info['topics_with_message_count']}
    assert qos['/objects'] == 'volatile' and qos['/flash/metadata'] == 'transient_local'
    assert qos.get('/map/markers') == 'transient_local'


def test_map_markers_are_the_lane_centre_lines(i80_bag):
    from flash_ros.map.roadmap import RoadMap
    from flash_ros.ros.codec import MARKER_ARRAY, deserialize

    (raw,) = list(bagio.read_raw(i80_bag, ['/map/markers']))
    markers = deserialize(raw.data, MARKER_ARRAY).markers
    lanes = RoadMap.for_site('i80').lanes
    assert len(markers) == len(lanes)
    for m, lane in zip(markers, lanes, strict=True):
        pts = np.array([[p.x, p.y] for p in m.points])
        assert np.allclose(pts, np.asarray(lane.centre)[:, :2])


def test_real_us101_subset_converts(shared_ngsim, tmp_path):
    out = tmp_path / 'us101'
    args = ['--site', 'us101', '--no-progress', '-o', str(out), str(shared_ngsim / US101_SUBSET)]
    assert ngsim_to_bag.main(args) == 0
    counts = bagio.topics(out)
    n = counts['/objects'][1]
    assert n > 1000 and counts['/flash/metadata'][1] == 1
    assert len(mcap_tables(out)) == n
    total = sum(len(f.objects) for f in bagio.read_frames(out))
    assert total == 155604


def test_split_and_window(shared_ngsim, tmp_path):
    src = shared_ngsim / 'replica' / 'sample-i80-0400-0401.txt.gz'
    out = tmp_path / 'test_split'
    code = ngsim_to_bag.main(['--site', 'i80', '--split', 'test', '--start', '40', '--duration', '15',
                              '--no-progress', '-o', str(out), str(src)])
    assert code == 0
    rows = read_ngsim(src).rows
    max_id = rows['vehicle'].max()
    t0 = rows['t'].min()
    got = list(bagio.read_frames(out))
    assert len(got) == 150
    ids = np.unique(np.concatenate([f.objects['id'] for f in got]))
    assert np.all(split_of(ids, max_id) == 'test')
    stamps = np.array([f.stamp for f in got])
    assert stamps.min() == pytest.approx(t0 + 40) and stamps.max() == pytest.approx(t0 + 54.9)
    meta = bagio.read_metadata(out)
    assert meta['recordings'][0]['split']['test'] == ids.tolist()
    assert meta['recordings'][0]['split']['train'] == []


def test_strict_failure_leaves_no_bag_lenient_counts(shared_ngsim, tmp_path):
    with gzip.open(shared_ngsim / 'replica' / 'sample-i80-0400-0401.txt.gz', 'rt') as fh:
        lines = [next(fh) for _ in range(3000)]
    lines[2500] = lines[2500].replace(' ', ' x', 1)
    bad = tmp_path / 'bad.txt'
    bad.write_text(''.join(lines))
    out = tmp_path / 'out_bag'
    assert ngsim_to_bag.main(['--site', 'i80', '--no-progress', '-o', str(out), str(bad)]) == 1
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ['bad.txt']
    assert ngsim_to_bag.main(['--site', 'i80', '--lenient', '--no-progress', '-o', str(out), str(bad)]) == 0
    meta = bagio.read_metadata(out)
    assert meta['sources'][0]['skipped_rows'] == 1 and meta['sources'][0]['rows_read'] == 2999
    # an existing bag is not replaced without --overwrite
    assert ngsim_to_bag.main(['--site', 'i80', '--no-progress', '-o', str(out), str(bad)]) == 1


def test_write_failure_mid_stream_leaves_nothing(tmp_path):
    def broken():
        for i in range(5):
            yield Frame(stamp=float(i), objects=np.zeros(3, OBJECT_DTYPE))
        raise RuntimeError('source died')

    out = tmp_path / 'b'
    with pytest.raises(RuntimeError, match='source died'):
        bagio.write_bag(out, broken(), site='i80')
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(bagio.BagError, match='no frames'):
        bagio.write_bag(out, iter(()), site='i80')
    assert list(tmp_path.iterdir()) == []


def test_bag_writer_records_predictions(tmp_path):
    from flash_ros.frame import PREDICTION_DTYPE, Predictions
    from flash_ros.ros.codec import POINTCLOUD2, encode_predictions

    tab = np.zeros(4, PREDICTION_DTYPE)
    tab['id'] = [1, 1, 2, 2]
    tab['t'] = [0.1, 0.2, 0.1, 0.2]
    with bagio.BagWriter(tmp_path / 'p') as w:
        w.add_topic('/predictions', POINTCLOUD2)
        for k in range(3):
            w.write('/predictions', k * 100_000_000, encode_predictions(Predictions(stamp=k * 0.1, table=tab)))
    got = list(bagio.read_predictions(tmp_path / 'p'))
    assert len(got) == 3 and all(np.array_equal(p.table, tab) for p in got)
    with pytest.raises(bagio.BagError, match='no topic'):
        bagio.read_metadata(tmp_path / 'p')


def test_metadata_is_json_in_the_bag(i80_bag):
    (raw,) = list(bagio.read_raw(i80_bag, ['/flash/metadata']))
    from flash_ros.ros.codec import decode_string

    assert json.loads(decode_string(raw.data))['sources'][0]['path'].endswith(I80_SCENE.split('/')[1])


def _periods_csv(path, periods, n_vehicles):
    """A partial NGSIM CSV with a Period column: per (period, first Global_Time, id shift), n_vehicles straight
    20-frame tracks."""
    lines = ['Period,Vehicle_ID,Frame_ID,Global_Time,Local_X,Local_Y\n']
    for period, epoch, shift in periods:
        for vid in range(1, n_vehicles + 1):
            for f in range(1, 21):
                lines.append(f'{period},{vid + shift},{f},{epoch + 100 * (f - 1)},6.0,{3.0 * f + 10 * vid}\n')
    path.write_text(''.join(lines))
    return path


def test_period_selection_and_id_conflicts(tmp_path):
    src = _periods_csv(tmp_path / 'two.csv',
                       (('0750am-0805am', 1118846979000, 0), ('0805am-0820am', 1118847842100, 5)), 10)
    out = tmp_path / 'both'
    # vehicles 9 and 10 are test in the first recording (M = 10) and train in the second (M = 15)
    assert ngsim_to_bag.main(['--site', 'us101', '--no-progress', '-o', str(out), str(src)]) == 1
    assert not out.exists()
    assert ngsim_to_bag.main(['--site', 'us101', '--no-progress', '--period', '0805am-0820am', '-o', str(out),
                              str(src)]) == 0
    meta = bagio.read_metadata(out)
    assert [r['period'] for r in meta['recordings']] == ['0805am-0820am']
    ids = np.unique(np.concatenate([f.objects['id'] for f in bagio.read_frames(out)]))
    assert ids.tolist() == list(range(6, 16))
    assert ngsim_to_bag.main(['--site', 'us101', '--no-progress', '--period', 'nope', '-o', str(tmp_path / 'x'),
                              str(src)]) == 1


def _assert_same_rows_but_last_bits(a: np.ndarray, b: np.ndarray) -> None:
    """Equal rows, floats allowed a few ulps apart (numpy 1.26's float64 arctan2 differs from 2.x's in the
    last bit on AVX-512 machines: the heading, then the centre y half a length behind the front)."""
    assert a.dtype == b.dtype and a.shape == b.shape
    for name in a.dtype.names:
        if a.dtype[name].kind == 'f':
            np.testing.assert_allclose(a[name], b[name], rtol=4 * np.finfo(a.dtype[name]).eps, atol=1e-12,
                                       err_msg=name)
        else:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_bundled_real_scene_bag_is_what_the_converter_makes(i80_bag, repo_root):
    """bags/i80_real_scene must be regenerated (make bags) whenever the reader or the codec changes."""
    bundled = repo_root / 'bags' / 'i80_real_scene'
    fresh = [m.data for m in bagio.read_raw(i80_bag, ['/objects'])]
    shipped = [m.data for m in bagio.read_raw(bundled, ['/objects'])]
    assert len(shipped) == len(fresh) == 101
    if shipped != fresh:  # the bag was made with numpy 2.x; another numpy rounds float64 arctan2 elsewhere
        assert [len(m) for m in shipped] == [len(m) for m in fresh]
        for a, b in zip(bagio.read_frames(bundled), bagio.read_frames(i80_bag), strict=True):
            assert (a.stamp, a.frame_id) == (b.stamp, b.frame_id)
            _assert_same_rows_but_last_bits(a.objects, b.objects)
    meta = bagio.read_metadata(bundled)
    assert meta['data'] == 'real NGSIM' and meta['site'] == 'i80'
    for name in ('us101_replica_test_60s', 'i80_replica_test_60s'):
        m = bagio.read_metadata(repo_root / 'bags' / name)
        assert m['data'] == 'simulated replica' and m['split_filter'] == 'test'
        assert bagio.topics(repo_root / 'bags' / name)['/objects'][1] == 600


def test_recordings_are_written_in_time_order(tmp_path):
    src = _periods_csv(tmp_path / 'rev.csv',  # the later recording first
                       (('0805am-0820am', 1118847842100, 0), ('0750am-0805am', 1118846979000, 0)), 3)
    out = tmp_path / 'rev_bag'
    assert ngsim_to_bag.main(['--site', 'us101', '--no-progress', '-o', str(out), str(src)]) == 0
    stamps = np.array([f.stamp for f in bagio.read_frames(out)])
    assert stamps.size == 40 and np.all(np.diff(stamps) > 0)
    assert stamps[0] == pytest.approx(1118846979.0)
