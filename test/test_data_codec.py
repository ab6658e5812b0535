"""PointCloud2 codec: round trips, agreement with rclpy's own CDR, and defensive decoding."""

from __future__ import annotations

import numpy as np
import pytest

from flash_ros.frame import OBJECT_DTYPE, PREDICTION_DTYPE, Frame, Predictions
from flash_ros.ros import codec
from flash_ros.ros.codec import CodecError, decode_objects, decode_predictions, encode_objects, encode_predictions


def random_objects(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obj = np.zeros(n, OBJECT_DTYPE)
    obj['id'] = rng.permutation(10 * n + 1)[:n] + 1
    for k in ('x', 'y', 'z', 'yaw', 'vx', 'vy', 'length', 'width'):
        obj[k] = rng.normal(size=n) * 100
    obj['class'] = rng.integers(0, 4, n)
    return obj


def random_predictions(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tab = np.zeros(n, PREDICTION_DTYPE)
    for k in PREDICTION_DTYPE.names:
        kind = PREDICTION_DTYPE.fields[k][0].kind
        tab[k] = rng.integers(0, 200, n) if kind in 'ui' else rng.normal(size=n)
    return tab


def test_objects_round_trip_exact():
    frame = Frame(stamp=1113433143.2, objects=random_objects(250))
    st = {}
    back = decode_objects(encode_objects(frame), stats=st)
    assert np.array_equal(back.objects, frame.objects)
    assert abs(back.stamp - frame.stamp) < 1e-6 and back.frame_id == 'map'
    assert st == {'received': 250, 'nonfinite': 0, 'bad_id': 0, 'duplicates': 0, 'rejected': 0}
    empty = decode_objects(encode_objects(Frame(stamp=3.0, objects=np.zeros(0, OBJECT_DTYPE))))
    assert empty.objects.size == 0 and empty.stamp == 3.0


def test_predictions_round_trip_exact():
    pred = Predictions(stamp=12.5, table=random_predictions(1000), frame_id='odom')
    back = decode_predictions(encode_predictions(pred))
    assert np.array_equal(back.table, pred.table) and back.frame_id == 'odom' and back.stamp == 12.5


@pytest.mark.ros
def test_layout_matches_rclpy_deserialisation():
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    frame = Frame(stamp=1118846985.2, objects=random_objects(17))
    msg = deserialize_message(encode_objects(frame), PointCloud2)
    assert (msg.height, msg.width, msg.point_step) == (1, 17, OBJECT_DTYPE.itemsize)
    assert msg.row_step == 17 * OBJECT_DTYPE.itemsize and msg.is_dense and not msg.is_bigendian
    assert [f.name for f in msg.fields] == list(OBJECT_DTYPE.names)
    assert [f.datatype for f in msg.fields] == [6, 8, 8, 7, 7, 7, 7, 7, 7, 2]  # x, y float64
    assert [f.offset for f in msg.fields] == [OBJECT_DTYPE.fields[n][1] for n in OBJECT_DTYPE.names]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1118846985, 200_000_000)
    table = np.frombuffer(bytes(msg.data), OBJECT_DTYPE)
    assert np.array_equal(table, frame.objects)


def test_compatible_types_are_converted():
    wide = np.dtype([('class', 'i4'), ('id', '>i4'), ('x', 'f8'), ('y', '>f8'), ('yaw', 'f4'), ('vx', 'f8'),
                     ('vy', 'f8'), ('extra', 'f8')])
    src = np.zeros(5, wide)
    src['id'] = [5, 4, 3, 2, 1]
    src['x'] = np.arange(5) * 1.5
    src['y'] = -np.arange(5)
    src['class'] = 3
    src['vx'] = 2.0
    src['extra'] = np.nan  # an unknown field never rejects a row
    msg = codec.table_msg(src, 7.0)
    frame = codec.decode_objects(codec.serialize(msg, codec.POINTCLOUD2))
    out = frame.objects
    assert out.dtype == OBJECT_DTYPE
    assert out['id'].tolist() == [5, 4, 3, 2, 1] and np.allclose(out['x'], src['x']) and np.allclose(out['y'], src['y'])
    assert np.all(out['class'] == 3) and np.all(out['length'] == np.float32(4.6)) and np.all(out['z'] == 0)


def test_big_endian_sender():
    obj = random_objects(6)
    msg = codec.objects_msg(Frame(2.0, obj))
    msg.data = np.frombuffer(obj.astype(OBJECT_DTYPE.newbyteorder('>')).tobytes(), np.uint8)
    msg.is_bigendian = True
    out = decode_objects(codec.serialize(msg, codec.POINTCLOUD2)).objects
    assert np.array_equal(out, obj)


def test_nonfinite_negative_and_duplicate_rows_are_dropped_and_counted():
    obj = random_objects(10)
    obj['x'][2] = np.nan
    obj['vy'][5] = np.inf
    obj['id'][7] = obj['id'][1]
    st = {}
    out = decode_objects(encode_objects(Frame(0.0, obj)), stats=st).objects
    assert st == {'received': 10, 'nonfinite': 2, 'bad_id': 0, 'duplicates': 1, 'rejected': 3}
    assert np.array_equal(out, obj[[0, 1, 3, 4, 6, 8, 9]])
    signed = np.zeros(3, [('id', 'i4'), ('x', 'f4'), ('y', 'f4'), ('yaw', 'f4'), ('vx', 'f4'), ('vy', 'f4')])
    signed['id'] = [1, -2, 3]
    st = {}
    out = codec.decode_objects_msg(codec.table_msg(signed, 0.0), stats=st).objects
    assert out['id'].tolist() == [1, 3] and st['bad_id'] == 1


@pytest.mark.parametrize('field', [f for f in OBJECT_DTYPE.names if OBJECT_DTYPE.fields[f][0].kind == 'f'])
@pytest.mark.parametrize('bad', [np.nan, np.inf, -np.inf])
def test_object_tables_compiled_check_catches_every_field(field, bad):
    """The object decoders' compiled pass (`_objects_clean`) passes a clean table whole and hands any row with a
    non-finite float in any field, or a repeated id, to the counting path: the same rows and counts as numpy."""
    obj = random_objects(40)
    assert codec._objects_clean(obj)
    st = {}
    assert codec._clean(obj, obj, 'id', st) is obj and st['rejected'] == 0
    bad_rows = obj.copy()
    bad_rows[field][[3, 17]] = bad
    assert not codec._objects_clean(bad_rows)
    st = {}
    out = decode_objects(encode_objects(Frame(0.0, bad_rows)), stats=st).objects
    assert st['nonfinite'] == 2 and st['rejected'] == 2
    assert np.array_equal(out, np.delete(obj, [3, 17]))
    twice = obj.copy()
    twice['id'][30] = twice['id'][0]
    assert not codec._objects_clean(twice)
    assert decode_objects(encode_objects(Frame(0.0, twice)), stats=st).objects.size == 39 and st['duplicates'] == 1


def _msg(objects=None):
    return codec.objects_msg(Frame(1.0, random_objects(4) if objects is None else objects))


@pytest.mark.parametrize('mutate, reason', [
    (lambda m: setattr(m, 'fields', [f for f in m.fields if f.name != 'vx']), r'missing required field\(s\) vx'),
    (lambda m: setattr(m.fields[0], 'datatype', 7), "field 'id' must be an integer type"),
    (lambda m: setattr(m.fields[1], 'datatype', 42), 'unknown PointField datatype 42'),
    (lambda m: setattr(m.fields[1], 'count', 3), 'has count 3'),
    (lambda m: setattr(m, 'point_step', 20), 'does not fit in point_step 20'),
    (lambda m: setattr(m, 'data', m.data[:-1]), f'data has {4 * OBJECT_DTYPE.itemsize - 1} bytes, expected 4 points'),
    (lambda m: setattr(m, 'row_step', 1), 'row_step 1 != point_step'),
    (lambda m: setattr(m, 'width', 5),
     rf'row_step {4 * OBJECT_DTYPE.itemsize} != point_step {OBJECT_DTYPE.itemsize} \* width 5'),
    (lambda m: m.fields.append(m.fields[2]), "field 'y' is declared twice"),
])
def test_structural_errors_raise_codec_error(mutate, reason):
    msg = _msg()
    mutate(msg)
    data = codec.serialize(msg, codec.POINTCLOUD2)
    with pytest.raises(CodecError, match=reason):
        decode_objects(data)


def test_garbage_and_wrong_type_raise_codec_error():
    with pytest.raises(CodecError, match='not a valid sensor_msgs/msg/PointCloud2'):
        decode_objects(b'\x00\x01\x00\x00garbage')
    with pytest.raises(CodecError, match='not a valid'):
        decode_objects(codec.encode_string('hello'))
    with pytest.raises(CodecError, match=r'missing required field\(s\) goal'):
        decode_predictions(encode_objects(Frame(0.0, random_objects(3))))


def test_string_and_clock_round_trip():
    assert codec.decode_string(codec.encode_string('{"site": "i80"}')) == '{"site": "i80"}'
    clock = codec.TYPESTORE.deserialize_cdr(codec.encode_clock(1113433143.2), codec.CLOCK)
    assert (clock.clock.sec, clock.clock.nanosec) == (1113433143, 200_000_000)


@pytest.mark.parametrize('n', [0, 1, 3, 250])
@pytest.mark.parametrize('frame_id', ['map', '', 'odom_frame'])
def test_fast_encoder_bytes_equal_rosbags_serializer(n, frame_id):
    frame = Frame(stamp=1118846985.2 + n, objects=random_objects(n), frame_id=frame_id)
    assert encode_objects(frame) == codec.serialize(codec.objects_msg(frame), codec.POINTCLOUD2)
    pred = Predictions(stamp=0.25 * n, table=random_predictions(n), frame_id=frame_id)
    assert encode_predictions(pred) == codec.serialize(codec.predictions_msg(pred), codec.POINTCLOUD2)


@pytest.mark.parametrize('n', [0, 1, 250])
def test_encoder_with_exact_header_stamp(n):
    """`header_stamp` (the node copies its input's stamp) gives the rosbags bytes with that stamp, nothing else."""
    pred = Predictions(stamp=1118846985.2, table=random_predictions(n))
    stamp = (1118846985, 200_000_123)  # not representable as float seconds
    msg = codec.predictions_msg(pred)
    msg.header.stamp = codec.Time(sec=stamp[0], nanosec=stamp[1])
    want = codec.serialize(msg, codec.POINTCLOUD2)
    assert encode_predictions(pred, header_stamp=stamp) == want
    strided = Predictions(stamp=pred.stamp, table=random_predictions(2 * n)[::2])  # not contiguous: still exact
    msg = codec.predictions_msg(strided)
    msg.header.stamp = codec.Time(sec=stamp[0], nanosec=stamp[1])
    assert encode_predictions(strided, header_stamp=stamp) == codec.serialize(msg, codec.POINTCLOUD2)
    big_endian = random_predictions(n).astype(PREDICTION_DTYPE.newbyteorder('>'))  # rosbags path
    assert codec.encode_table(big_endian, pred.stamp, header_stamp=stamp)[4:12] == want[4:12]


FLOAT_TYPES = ('<f4', '<f8', '>f4', '>f8')
INT_TYPES = ('<u4', '<i4', '<u2', '<i2', 'u1', '>u4')


def test_any_compatible_layout_decodes_like_numpy():
    """Random field orders, widths, padding and bad rows: decode == the numpy conversion of the kept rows."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=60, deadline=None)
    @given(st.data())
    def check(data):
        names = data.draw(st.permutations(['id', 'x', 'y', 'yaw', 'vx', 'vy', 'length', 'class']))
        formats = [data.draw(st.sampled_from(INT_TYPES if n in ('id', 'class') else FLOAT_TYPES)) for n in names]
        pad = data.draw(st.integers(0, 7))
        dt = np.dtype({'names': names, 'formats': formats})
        dt = np.dtype({'names': names, 'formats': formats, 'offsets': [dt.fields[n][1] for n in names],
                       'itemsize': dt.itemsize + pad})
        n = data.draw(st.integers(0, 40))
        rng = np.random.default_rng(data.draw(st.integers(0, 2 ** 32 - 1)))
        src = np.zeros(n, dt)
        src['id'] = rng.integers(0, 30, n)  # repeated ids happen
        src['class'] = rng.integers(0, 4, n)
        for k in ('x', 'y', 'yaw', 'vx', 'vy', 'length'):
            src[k] = rng.normal(size=n) * 50
        if n:
            src['x'][rng.integers(0, n)] = np.nan
        msg = codec.table_msg(np.ascontiguousarray(src), 4.0)
        # table_msg writes little endian; the decoder must honour the declared offsets and padding
        st_ = {}
        out = decode_objects(codec.serialize(msg, codec.POINTCLOUD2), stats=st_).objects
        finite = np.isfinite(src['x'].astype(np.float64))
        _, first = np.unique(src['id'][finite], return_index=True)
        keep = np.flatnonzero(finite)[np.sort(first)]
        assert out.size == keep.size == st_['received'] - st_['rejected']
        assert np.array_equal(out['id'], src['id'][keep].astype(np.uint32))
        for k in ('x', 'y', 'yaw', 'vx', 'vy', 'length'):
            assert np.array_equal(out[k], src[k][keep].astype(OBJECT_DTYPE[k])), k
        assert np.all(out['width'] == np.float32(1.8)) and np.all(out['z'] == 0)

    check()


def test_dds_padded_and_big_endian_cdr_decode():
    data = encode_objects(Frame(1.0, random_objects(5)))
    padded = data + b'\0' * (-len(data) % 4 or 4)  # DDS pads the payload to a multiple of 4 bytes
    assert np.array_equal(decode_objects(padded).objects, decode_objects(data).objects)
    big = codec.TYPESTORE.serialize_cdr(codec.objects_msg(Frame(1.0, random_objects(5))), codec.POINTCLOUD2,
                                        little_endian=False)
    assert np.array_equal(decode_objects(bytes(big)).objects, decode_objects(data).objects)
    with pytest.raises(CodecError, match='not a valid sensor_msgs/msg/PointCloud2'):
        decode_objects(data[:-10])


@pytest.mark.parametrize('n', [0, 1, 5, 250])
@pytest.mark.parametrize('frame_id', ['map', '', 'odom_frame'])
def test_own_layout_is_read_directly_and_as_the_generic_decoder_reads_it(n, frame_id):
    """encode_table's own layout (the node's, the converter's and the bags' messages) is read without the generic
    deserializer (`_own_layout`), to the same rows, stamp, frame id and counts; anything else is not, and still
    decodes (or is rejected) on the generic path."""
    obj = random_objects(n, seed=n)
    if n >= 5:
        obj['x'][2], obj['id'][4] = np.nan, obj['id'][0]  # a non-finite and a repeated row: dropped, counted
    data = encode_objects(Frame(1118846985.2 + n, obj, frame_id))
    generic_stats, fast_stats = {}, {}
    generic = codec.decode_objects_msg(codec.deserialize(data, codec.POINTCLOUD2), stats=generic_stats)
    for raw in (data, data + b'\0' * (-len(data) % 4)):  # as sent, and padded by DDS to a multiple of 4
        assert codec._own_layout(raw, OBJECT_DTYPE) is not None
        fast = decode_objects(raw, stats=fast_stats)
        assert (fast.stamp, fast.frame_id, fast_stats) == (generic.stamp, generic.frame_id, generic_stats)
        assert fast.objects.dtype == generic.objects.dtype and fast.objects.tobytes() == generic.objects.tobytes()
    others = [data[:-1], data + b'\0' * 4, data[:-1] + b'\0', data + b'\1',
              bytes(codec.TYPESTORE.serialize_cdr(codec.objects_msg(Frame(1.0, obj, frame_id)), codec.POINTCLOUD2,
                                                  little_endian=False))]
    msg = codec.objects_msg(Frame(1.0, obj, frame_id))
    msg.fields = msg.fields[::-1]  # the same fields in another order: a valid table in another layout
    others.append(codec.serialize(msg, codec.POINTCLOUD2))
    for raw in others:
        assert codec._own_layout(raw, OBJECT_DTYPE) is None
    assert np.array_equal(decode_objects(others[-1]).objects, generic.objects)
