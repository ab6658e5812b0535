"""NGSIM reader: formats, units and frame, causal kinematics, validation messages, real files."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from flash_ros.data.kinematics import causal_slope
from flash_ros.data.ngsim import (
    DEFAULT_CLASS,
    DEFAULT_LENGTH_M,
    DEFAULT_WIDTH_M,
    FT,
    MAX_YAW,
    RAW_COLUMNS,
    TRACK_DTYPE,
    NgsimError,
    frames,
    read_ngsim,
    segments,
)
from flash_ros.frame import OBJECT_DTYPE

PORTAL_COLUMNS = ('Vehicle_ID', 'Frame_ID', 'Total_Frames', 'Global_Time', 'Local_X', 'Local_Y', 'Global_X',
                  'Global_Y', 'v_length', 'v_Width', 'v_Class', 'v_Vel', 'v_Acc', 'Lane_ID', 'O_Zone', 'D_Zone',
                  'Int_ID', 'Section_ID', 'Direction', 'Movement', 'Preceding', 'Following', 'Space_Headway',
                  'Time_Headway', 'Location')


@pytest.fixture(scope='module')
def raw_lines(shared_ngsim) -> list[str]:
    """The first 4000 rows of the committed I-80 replica sample (simulated, raw 18-column format)."""
    with gzip.open(shared_ngsim / 'replica' / 'sample-i80-0400-0401.txt.gz', 'rt') as fh:
        return [next(fh) for _ in range(4000)]


def write(path: Path, lines: list[str]) -> Path:
    path.write_text(''.join(lines))
    return path


def _first_rows(rows: np.ndarray) -> np.ndarray:
    """A track's first row (its velocity is unknown: 0)."""
    return np.r_[True, (rows['vehicle'][1:] != rows['vehicle'][:-1]) | (rows['period'][1:] != rows['period'][:-1])]


def table(lines: list[str]) -> np.ndarray:
    return np.array([[float(v) for v in ln.split()] for ln in lines])


def test_raw_rows_units_frame_and_centre(tmp_path, raw_lines):
    tracks = read_ngsim(write(tmp_path / 'raw.txt', raw_lines))
    rows = tracks.rows
    assert rows.dtype == TRACK_DTYPE
    assert len(rows) == len(raw_lines)
    order = np.lexsort((rows['frame'], rows['vehicle'], rows['period']))
    assert np.array_equal(order, np.arange(len(rows)))
    ref = table(raw_lines)
    ref = ref[np.lexsort((ref[:, 1], ref[:, 0]))]
    col = {c: ref[:, i] for i, c in enumerate(RAW_COLUMNS)}
    assert np.array_equal(rows['vehicle'], col['Vehicle_ID'])
    assert np.array_equal(rows['frame'], col['Frame_ID'])
    assert np.allclose(rows['t'], col['Global_Time'] / 1000.0, rtol=0, atol=1e-6)
    # centre = front centre (x = 0.3048 Local_Y, y = -0.3048 Local_X) half a length back along the heading
    half = 0.5 * col['v_Length'] * FT
    assert np.allclose(rows['x'] + half * np.cos(rows['yaw']), FT * col['Local_Y'], atol=1e-6)
    assert np.allclose(rows['y'] + half * np.sin(rows['yaw']), -FT * col['Local_X'], atol=1e-6)
    assert np.allclose(rows['length'], col['v_Length'] * FT, atol=1e-6)
    assert np.array_equal(rows['lane'], col['Lane_ID'])
    assert np.array_equal(rows['cls'], col['v_Class'])
    # the last-frame speed follows the simulator's v_Vel up to the replica's position noise (a last-frame
    # difference carries all of it: median 0.21 m/s on this sample; the old centred 1.1-s fit had < 0.15)
    first = np.r_[True, rows['vehicle'][1:] != rows['vehicle'][:-1]]
    err = (rows['speed'] - col['v_Vel'] * FT)[~first]
    assert np.median(np.abs(err)) < 0.3
    assert np.all(rows['speed'][first] == 0.0)  # a track's first row: velocity unknown
    assert tracks.skipped == 0 and tracks.lane_source == 'file'


def test_same_rows_from_raw_portal_csv_and_partial_csv(tmp_path, raw_lines):
    raw = read_ngsim(write(tmp_path / 'raw.txt', raw_lines)).rows
    ref = table(raw_lines)
    zeros = np.zeros(len(ref))
    portal = np.column_stack([ref[:, :14], zeros, zeros, zeros, zeros, zeros, zeros, ref[:, 14:]])
    lines = [','.join(PORTAL_COLUMNS) + '\n'] + [','.join(f'{v:.15g}' for v in r) + ',us-101\n' for r in portal]
    p = tmp_path / 'portal.csv.gz'
    with gzip.open(p, 'wt') as fh:
        fh.writelines(lines)
    got = read_ngsim(p).rows
    for name in TRACK_DTYPE.names:
        assert np.allclose(got[name], raw[name], atol=1e-9), name
    # a partial CSV with a subset of the columns in another order
    keep = ['Local_Y', 'Frame_ID', 'Vehicle_ID', 'Local_X', 'Lane_ID', 'v_Length', 'v_Width', 'v_Class',
            'Global_Time']
    idx = [RAW_COLUMNS.index(c) for c in keep]
    lines = [','.join(keep) + '\n'] + [','.join(f'{r[i]:.15g}' for i in idx) + '\n' for r in ref]
    got = read_ngsim(write(tmp_path / 'partial.csv', lines)).rows
    for name in TRACK_DTYPE.names:
        assert np.allclose(got[name], raw[name], atol=1e-9), name


def test_partial_csv_defaults_time_from_frames_and_lane_from_map(tmp_path, raw_lines):
    from flash_ros.map.roadmap import RoadMap

    ref = table(raw_lines)
    idx = [RAW_COLUMNS.index(c) for c in REQUIRED_ORDER]
    lines = [','.join(REQUIRED_ORDER) + '\n'] + [','.join(f'{r[i]:.15g}' for i in idx) + '\n' for r in ref]
    path = write(tmp_path / 'min.csv', lines)
    none = read_ngsim(path)
    assert none.lane_source == 'none' and np.all(none.rows['lane'] == 0)
    assert np.allclose(none.rows['t'], (none.rows['frame'] - 1) * 0.1)
    assert np.all(none.rows['length'] == np.float32(DEFAULT_LENGTH_M))
    assert np.all(none.rows['width'] == np.float32(DEFAULT_WIDTH_M))
    assert np.all(none.rows['cls'] == DEFAULT_CLASS)
    mapped = read_ngsim(path, roadmap=RoadMap.for_site('i80'))
    assert mapped.lane_source == 'map'
    truth = ref[np.lexsort((ref[:, 1], ref[:, 0])), RAW_COLUMNS.index('Lane_ID')]
    assert np.mean(mapped.rows['lane'] == truth) > 0.99


REQUIRED_ORDER = ['Vehicle_ID', 'Frame_ID', 'Local_X', 'Local_Y']


def test_period_column_keys_recordings(tmp_path):
    lines = ['Period,Vehicle_ID,Frame_ID,Local_X,Local_Y\n']
    for period in ('0750am-0805am', '0805am-0820am'):
        for f in range(1, 21):
            lines.append(f'{period},7,{f},6.0,{10.0 + 3.0 * f}\n')
    tracks = read_ngsim(write(tmp_path / 'p.csv', lines))
    assert tracks.periods == ['0750am-0805am', '0805am-0820am']
    assert np.array_equal(np.bincount(tracks.rows['period']), [20, 20])
    assert np.allclose(tracks.rows['speed'][~_first_rows(tracks.rows)], 30.0 * FT)


def test_kinematics_are_causal_last_frame_differences(tmp_path):
    # 3 s at 10 m/s along the road, drifting right at 0.5 m/s, then braking at 2 m/s^2
    t = np.arange(60) * 0.1
    s = np.where(t < 3.0, 10.0 * t, 30.0 + 10.0 * (t - 3.0) - (t - 3.0) ** 2)
    lat = 0.05 * np.minimum(t, 3.0) * 10.0
    lines = ['Vehicle_ID,Frame_ID,Local_X,Local_Y,v_Length\n'] + [
        f'1,{i + 1},{6.0 + lat[i] / FT:.6f},{100 + s[i] / FT:.6f},15.0\n' for i in range(60)]
    rows = read_ngsim(write(tmp_path / 'k.csv', lines)).rows
    want = np.arctan2(-0.5, 10.0)
    np.testing.assert_allclose(rows['yaw'][1:30], want, atol=1e-6)  # the front's direction of travel
    # velocity: the centre's last-frame difference, exactly; 0 at the first row
    np.testing.assert_allclose(rows['vx'][1:], np.diff(rows['x']) / 0.1, atol=1e-9)
    np.testing.assert_allclose(rows['vy'][1:], np.diff(rows['y']) / 0.1, atol=1e-9)
    assert rows['vx'][0] == 0.0 and rows['vy'][0] == 0.0
    # the acceleration column: the slope of the last second of speeds, exact on a constant deceleration
    np.testing.assert_allclose(rows['accel'][45:], -2.0, atol=0.05)
    # least-squares slope, never the first row, 0 with fewer than 3 rows
    v = np.r_[0.0, 1.0 + 2.0 * np.arange(1, 8) * 0.1]
    sl = causal_slope(v, np.arange(8) * 0.1, np.array([0]), np.array([8]), 10)
    assert sl[:3].tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(sl[3:], 2.0, atol=1e-9)


def test_segments_break_at_gaps_and_vehicles():
    rows = np.zeros(7, TRACK_DTYPE)
    rows['vehicle'] = [1, 1, 1, 1, 2, 2, 2]
    rows['frame'] = [1, 2, 4, 5, 5, 6, 7]
    start, length = segments(rows)
    assert start.tolist() == [0, 2, 4] and length.tolist() == [2, 2, 3]


def test_heading_held_while_stopped_and_clipped_when_crawling_sideways(tmp_path):
    # 4 s at 10 m/s along the road drifting right at 0.5 m/s, then 4 s stopped with 0.3 ft noise (white: rougher
    # than real NGSIM)
    rng = np.random.default_rng(2)
    t = np.arange(40) * 0.1
    ly = np.r_[t * 10.0, np.full(40, 40.0)] / FT + 100
    lx = np.r_[6.0 + t * 0.5 / FT, np.full(40, 6.0 + 3.9 * 0.5 / FT)] + np.r_[np.zeros(40), rng.normal(0, 0.3, 40)]
    lines = ['Vehicle_ID,Frame_ID,Local_X,Local_Y\n'] + [f'1,{i + 1},{x:.4f},{y:.4f}\n' for i, (x, y) in
                                                         enumerate(zip(lx, ly, strict=True))]
    rows = read_ngsim(write(tmp_path / 's.csv', lines)).rows
    want = np.arctan2(-0.5, 10.0)
    assert np.allclose(rows['yaw'][1:40], want, atol=1e-3)
    assert np.allclose(rows['yaw'][52:], rows['yaw'][52], atol=1e-12)  # held while stopped (noise only)
    assert abs(rows['yaw'][52] - want) < 0.02
    # sliding sideways (0.5 m/s forward, 2.5 m/s lateral, as SUMO's crawling lane changes): yaw clipped to
    # +-MAX_YAW (20 deg); crawling (1 m/s lateral): below HEADING_MIN_SPEED, the heading is never taken from it
    for lat, slide in ((0.25, True), (0.1, False)):
        lines = ['Vehicle_ID,Frame_ID,Local_X,Local_Y\n'] + [
            f'2,{i + 1},{6 + i * lat / FT:.4f},{100 + i * 0.05 / FT:.4f}\n' for i in range(40)]
        rows = read_ngsim(write(tmp_path / 'c.csv', lines)).rows
        assert rows['yaw'][0] == 0.0  # the first row has no direction yet
        assert np.allclose(rows['yaw'][1:], -MAX_YAW if slide else 0.0)
        assert np.allclose(np.hypot(rows["vx"], rows["vy"])[2:], np.hypot(0.5, 10 * lat), atol=1e-3)  # 4-decimal text


def test_frames_group_by_time(tmp_path, raw_lines):
    rows = read_ngsim(write(tmp_path / 'raw.txt', raw_lines)).rows
    out = list(frames(rows))
    assert sum(len(f.objects) for f in out) == len(rows)
    stamps = np.array([f.stamp for f in out])
    assert np.all(np.diff(stamps) > 0)
    for f in out[:50]:
        assert f.objects.dtype == OBJECT_DTYPE
        assert np.all(np.diff(f.objects['id'].astype(np.int64)) > 0)
        sel = rows[np.abs(rows['t'] - f.stamp) < 1e-3]
        assert np.array_equal(sel['vehicle'], f.objects['id'])
        assert np.allclose(sel['x'], f.objects['x'], atol=1e-3)


# --------------------------------------------------------------------------- bad input

BAD_CASES = {
    'truncated': (lambda parts: parts[:12], 'expected 18 columns, got 12'),
    'non_numeric': (lambda parts: parts[:5] + ['12.3abc'] + parts[6:], 'is not a number'),
}


@pytest.mark.parametrize('case', sorted(BAD_CASES))
def test_bad_field_names_file_and_line(tmp_path, raw_lines, case):
    edit, reason = BAD_CASES[case]
    lines = list(raw_lines)
    lines[2999] = ' '.join(edit(lines[2999].split())) + '\n'
    path = write(tmp_path / 'bad.txt', lines)
    for chunk in (1 << 20, 4096):  # one chunk, and many (the bad row deep in a later chunk)
        with pytest.raises(NgsimError, match=rf'^{path}:3000: .*{reason}'):
            read_ngsim(path, chunk_bytes=chunk)
    lenient = read_ngsim(path, strict=False)
    assert lenient.skipped == 1 and len(lenient.rows) == len(raw_lines) - 1
    assert lenient.errors[0].startswith(f'{path}:3000:')


def test_duplicate_and_backwards_frames(tmp_path, raw_lines):
    lines = list(raw_lines)
    lines.insert(1001, lines[1000])  # duplicated (vehicle, frame): new line 1002
    path = write(tmp_path / 'dup.txt', lines)
    with pytest.raises(NgsimError, match=rf'^{path}:1002: duplicated \(vehicle, frame\).*line 1001'):
        read_ngsim(path, chunk_bytes=4096)
    lenient = read_ngsim(path, strict=False, chunk_bytes=4096)
    assert lenient.skipped == 1 and len(lenient.rows) == len(raw_lines)
    lines = list(raw_lines)
    a, b = lines[2000].split(), lines[2001].split()
    assert a[0] == b[0]
    lines[2000], lines[2001] = lines[2001], lines[2000]  # the same vehicle's frames swapped
    path = write(tmp_path / 'back.txt', lines)
    with pytest.raises(NgsimError, match=rf'^{path}:2002: frame goes backwards'):
        read_ngsim(path)


def test_duplicate_across_chunk_boundary(tmp_path, raw_lines):
    lines = list(raw_lines) + [raw_lines[-1]]
    path = write(tmp_path / 'tail.txt', lines)
    with pytest.raises(NgsimError, match=rf'^{path}:{len(lines)}: duplicated'):
        read_ngsim(path, chunk_bytes=len(''.join(lines[:-1]).encode()))


def test_empty_missing_and_corrupt_files(tmp_path, raw_lines):
    empty = write(tmp_path / 'empty.txt', [])
    with pytest.raises(NgsimError, match=rf'^{empty}:1: empty file'):
        read_ngsim(empty)
    with pytest.raises(NgsimError, match='file not found'):
        read_ngsim(tmp_path / 'nope.txt')
    header_only = write(tmp_path / 'h.csv', ['Vehicle_ID,Frame_ID,Local_X,Local_Y\n'])
    with pytest.raises(NgsimError, match=rf'^{header_only}:1: no valid rows'):
        read_ngsim(header_only)
    gz = tmp_path / 'cut.txt.gz'
    gz.write_bytes(gzip.compress(''.join(raw_lines).encode())[:20000])
    with pytest.raises(NgsimError, match=rf'^{gz}:\d+: '):
        read_ngsim(gz)


def test_partial_csv_bad_rows(tmp_path):
    good = [f'5,{f},6.0,{3.0 * f:.1f}\n' for f in range(1, 40)]
    head = ['Vehicle_ID,Frame_ID,Local_X,Local_Y\n']
    cases = {
        'short': (good[:10] + ['5,11,6.0\n'] + good[11:], 12, 'expected 4 columns, got 3'),
        'text': (good[:10] + ['5,11,six,33\n'] + good[11:], 12, r'column 3 \(Local_X\) is not a number'),
        'empty': (good[:10] + ['5,11,,33\n'] + good[11:], 12, 'column 3 .Local_X. is not a number: an empty field'),
        'dup': (good[:10] + [good[9]] + good[10:], 12, r'duplicated \(vehicle, frame\)'),
        'back': (good[:10] + [good[3]] + good[10:], 12, 'frame goes backwards'),
        'id': (good[:10] + ['5.5,11,6,33\n'] + good[11:], 12, 'Vehicle_ID must be a non-negative integer'),
    }
    for name, (body, line, reason) in cases.items():
        path = write(tmp_path / f'{name}.csv', head + body)
        with pytest.raises(NgsimError, match=rf'^{path}:{line}: {reason}'):
            read_ngsim(path)
        assert read_ngsim(path, strict=False).skipped == 1, name
    missing = write(tmp_path / 'cols.csv', ['Vehicle_ID,Frame_ID,Local_X\n'] + ['1,1,2\n'])
    with pytest.raises(NgsimError, match=rf'^{missing}:1: header lacks required column\(s\) Local_Y'):
        read_ngsim(missing)


# --------------------------------------------------------------------------- real data

def test_real_i80_scene(shared_ngsim):
    tracks = read_ngsim(shared_ngsim / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz', site='i80')
    rows = tracks.rows
    assert len(rows) == 20200 and np.unique(rows['vehicle']).size == 200
    assert tracks.lane_source == 'file' and set(np.unique(rows['lane'])) <= set(range(1, 8))
    # the scene's speeds (SOURCES.md: 1/50/99 % = 1.1 / 6.9 / 16.2 m/s)
    assert np.allclose(np.percentile(rows['speed'][~_first_rows(rows)], [1, 50, 99]), [1.1, 6.9, 16.2], atol=0.4)
    assert len(list(frames(rows))) == 101


def test_real_us101_subset_lanes_from_map(shared_ngsim):
    tracks = read_ngsim(shared_ngsim / 'us101' / 'us101_subset_0750am-0805am.csv.gz', site='us101')
    rows = tracks.rows
    assert len(rows) == 155604 and np.unique(rows['vehicle']).size == 290
    assert tracks.periods == ['0750am-0805am'] and tracks.lane_source == 'map'
    assert np.all(rows['length'] == np.float32(DEFAULT_LENGTH_M))
    # front-centre lane band (SOURCES.md: lane = floor(Local_X / 12) + 1) agrees with the map's lanes
    front_y = rows['y'] + 0.5 * rows['length'] * np.sin(rows['yaw'])
    band = np.floor(-front_y / FT / 12.0) + 1
    assert np.mean(band == rows['lane']) > 0.995


def test_reader_thread_stops_after_a_strict_error(tmp_path, raw_lines):
    import threading

    lines = list(raw_lines)
    lines[10] = 'not a row\n'
    path = write(tmp_path / 'early.txt', lines)
    before = threading.active_count()
    for _ in range(3):
        with pytest.raises(NgsimError, match=rf'^{path}:11: '):
            read_ngsim(path, chunk_bytes=4096)
    assert threading.active_count() == before


def test_portal_csv_location_filter_and_recordings(tmp_path):
    """Portal-shaped CSV: two sites mixed, one site's two recordings reusing vehicle ids, quoted numbers."""
    head = ','.join(PORTAL_COLUMNS) + '\n'

    def row(vid, frame, epoch, local_y, location, quoted=False):
        gt = epoch + 100 * (frame - 1)
        gts = f'"{gt:,}"' if quoted else str(gt)
        vals = [str(vid), str(frame), '50', gts, '6.0', f'{local_y:.3f}', '0', '0', '15.0', '6.0', '2', '30', '0',
                '1', '', '', '', '', '', '', '0', '0', '0', '0', location]
        return ','.join(vals) + '\n'

    e1, e2 = 1118846979000, 1118847842100  # US-101 0750 and 0805 recording starts
    lines = [head]
    for f in range(1, 31):
        lines.append(row(3, f, e1, 10 + 3.0 * f, 'us-101', quoted=(f == 7)))
        lines.append(row(3, f, e2, 20 + 3.0 * f, 'us-101'))
        lines.append(row(3, f, 1113433135300, 5 + 3.0 * f, 'i-80'))
    path = write(tmp_path / 'portal.csv', lines)
    tracks = read_ngsim(path, site='us101')
    assert len(tracks.rows) == 60 and len(tracks.periods) == 2
    assert np.array_equal(np.bincount(tracks.rows['period']), [30, 30])
    first = tracks.rows[tracks.rows['period'] == 0]
    assert np.allclose(first['t'], (e1 + 100.0 * (first['frame'] - 1)) / 1000.0)
    assert np.allclose(first['speed'][~_first_rows(first)], 30.0 * FT)
    assert len(read_ngsim(path, site='i80').rows) == 30


def test_sort_accepts_shuffled_rows_and_still_finds_duplicates(tmp_path, raw_lines):
    sorted_rows = read_ngsim(write(tmp_path / 'raw.txt', raw_lines)).rows
    rng = np.random.default_rng(5)
    shuffled = [raw_lines[i] for i in rng.permutation(len(raw_lines))]
    path = write(tmp_path / 'shuffled.txt', shuffled)
    with pytest.raises(NgsimError, match='frame goes backwards'):
        read_ngsim(path)
    got = read_ngsim(path, sort=True, chunk_bytes=8192).rows
    assert np.array_equal(got, sorted_rows)
    dup = shuffled[:500] + [shuffled[100]] + shuffled[500:]
    path = write(tmp_path / 'dup.txt', dup)
    with pytest.raises(NgsimError, match=rf'^{path}:501: duplicated \(vehicle, frame\).*also at line 101'):
        read_ngsim(path, sort=True)
    lenient = read_ngsim(path, sort=True, strict=False)
    assert lenient.skipped == 1 and np.array_equal(lenient.rows, sorted_rows)
