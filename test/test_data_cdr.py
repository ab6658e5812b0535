"""flash_ros.ros.cdr: CDR layouts derived from message definitions, checked against rosbags' own serializer.

For every message of Autoware's real autoware_perception_msgs and of flash_msgs (their installed
.msg files), and a few Jazzy ones, a record laid out by `record_dtype` at every start phase, with
its counts filled and distinct bytes in every field, must be read by rosbags and written back by
rosbags to the same bytes: the layout (offsets, padding, counts) is then exactly CDR's.
"""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from flash_ros.ros import cdr, interfaces

STORE = get_typestore(Stores.ROS2_JAZZY)
PACKAGES = ('autoware_perception_msgs', 'flash_msgs')
JAZZY = ('sensor_msgs/msg/PointCloud2', 'visualization_msgs/msg/Marker', 'geometry_msgs/msg/PoseWithCovariance')


def _lengths(msgtype: str, prefix: str = '', n: int = 2) -> dict[str, int]:
    """A length for every sequence and string reachable from msgtype (2 elements, 3 characters)."""
    out = {}
    for name, (kind, desc) in STORE.fielddefs[msgtype][1]:
        path = f'{prefix}{name}'
        if kind == 1 and desc[0] == 'string':
            out[path] = 3 if not desc[1] else min(3, desc[1])
        elif kind == 2:
            out.update(_lengths(desc, path + '.', n))
        elif kind in (3, 4):
            (ekind, edesc), count = desc
            if kind == 4:
                out[path] = n if not count else min(n, count)
            if ekind == 2:
                out.update(_lengths(edesc, path + '.', n))
    return out


def _types() -> list:
    """Every message of the packages; a package that is not installed is one `ros` test that fails on it
    (so a ROS run without Autoware's package fails, and the ROS-free run skips it)."""
    names: list = list(JAZZY)
    for pkg in PACKAGES:
        try:
            names += interfaces.register(STORE, pkg)
        except FileNotFoundError:
            names.append(pytest.param(pkg, marks=pytest.mark.ros, id=f'{pkg}-not-installed'))
    return names


def _fill(records: np.ndarray, rng: np.random.Generator) -> None:
    """Random bytes in every data field (strings: letters; bools: 0/1); counts left as fill_counts set them."""
    dt = records.dtype
    for name in dt.names:
        sub = dt.fields[name][0]
        if name.startswith('#'):
            continue
        if sub.base.names is not None:
            _fill(records[name], rng)
        elif sub.kind == 'S':
            records[name] = b'abc'[:sub.itemsize - 1]
        elif sub.base.kind == 'u' and sub.base.itemsize == 1:
            records[name] = rng.integers(0, 2, size=records[name].shape)  # valid for bool fields too
        else:
            raw = records[name]
            raw[...] = rng.integers(1, 100, size=raw.shape).astype(raw.dtype)


def _wrapped(msgtype: str, phase: int) -> str:
    """A message type of `phase` uint8s then msgtype: msgtype starts `phase` bytes past an 8-aligned offset."""
    from rosbags.typesys import get_types_from_msg

    name = f'flash_test/msg/Wrap{phase}{msgtype.replace("/", "_")}'.replace('_msg_', '')
    if name not in STORE.types:
        STORE.register(get_types_from_msg(f'uint8[{phase}] lead\n{msgtype} m\n', name))
    return name


@pytest.mark.parametrize('msgtype', _types())
def test_layout_equals_rosbags_serializer_at_every_phase(msgtype):
    if '/' not in msgtype:  # a package that was not found at collection
        interfaces.register(STORE, msgtype)  # raises: not installed
    rng = np.random.default_rng(7)
    lengths = _lengths(msgtype)
    for phase in range(8):
        rec = np.zeros(1, cdr.record_dtype(STORE, msgtype, phase=phase, lengths=lengths))
        cdr.fill_counts(rec)
        _fill(rec, rng)
        raw = cdr.ENCAPSULATION + bytes(phase) + rec.tobytes()
        outer = _wrapped(msgtype, phase) if phase else msgtype
        msg = STORE.deserialize_cdr(raw, outer)
        assert bytes(STORE.serialize_cdr(msg, outer)) == raw, (msgtype, phase)


def test_missing_and_unused_lengths_are_named():
    with pytest.raises(cdr.LayoutError, match='frame_id: a sequence or string needs its length'):
        cdr.record_dtype(STORE, 'std_msgs/msg/Header', lengths={})
    with pytest.raises(cdr.LayoutError, match='nonsense'):
        cdr.record_dtype(STORE, 'std_msgs/msg/Header', lengths={'frame_id': 1, 'nonsense': 2})
    with pytest.raises(cdr.LayoutError, match='not registered'):
        cdr.record_dtype(STORE, 'no_pkg/msg/Nothing')
