"""CDR layouts as numpy record dtypes, derived from message definitions (never typed by hand).

A message whose sequences and strings have known lengths has a fixed CDR layout: every field
sits at an offset given by the field order of its `.msg` file and by CDR's alignment rule
(a primitive of n bytes starts at a multiple of min(n, 8), counted from after the 4-byte
encapsulation header; a sequence or string starts with a uint32 count). `record_dtype` builds
that layout as a nested numpy structured dtype from the field definitions a rosbags typestore
holds (registered from the interface package's installed `.msg` files), so encoders and
decoders fill and read whole arrays of messages with vectorised field assignments.

Naming: a field keeps its `.msg` name; a sequence `s` of length k becomes the count field
`#s` (uint32) and, if k > 0, the field `s` with k elements; a string `s` of n characters
becomes `#s` (n + 1) and `s` (n + 1 bytes, NUL-terminated). Lengths are given by dotted path
(`'kinematics.predicted_paths'`, `'kinematics.predicted_paths.path'`); one length per path gives
every element of a sequence the same inner lengths (one subarray field, when the elements
follow each other without padding), a list of one length per element gives each its own; elements
of their own layouts become fields `s[0]`, `s[1]`, ...
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache

import numpy as np

#: ROS 2 primitive -> numpy little-endian format
PRIMITIVES = {'bool': 'u1', 'byte': 'u1', 'char': 'u1', 'uint8': 'u1', 'int8': 'i1', 'uint16': '<u2',
              'int16': '<i2', 'uint32': '<u4', 'int32': '<i4', 'uint64': '<u8', 'int64': '<i8',
              'float32': '<f4', 'float64': '<f8'}
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4


class LayoutError(ValueError):
    """A message type whose CDR layout cannot be a fixed record (what and where)."""


def _pad(pos: int, align: int) -> int:
    return pos + (-pos % align)


class _Builder:
    """Lays fields out from absolute position `pos` (mod 8 is what matters); returns nested dtypes."""

    def __init__(self, typestore, lengths: Mapping[str, int]):
        self.ts = typestore
        self.lengths = dict(lengths)
        self.used: set[str] = set()

    def length(self, path: str, bound: int) -> int:
        if path not in self.lengths:
            raise LayoutError(f'{path}: a sequence or string needs its length (lengths={{{path!r}: n}})')
        n = int(self.lengths[path])
        if n < 0 or (bound and n > bound):
            raise LayoutError(f'{path}: length {n} outside 0..{bound or "unbounded"}')
        self.used.add(path)
        return n

    def struct(self, msgtype: str, pos: int, path: str) -> tuple[np.dtype, int]:
        """(dtype with offsets relative to `pos`, end position) of msgtype starting at absolute `pos`."""
        if msgtype not in self.ts.fielddefs:
            raise LayoutError(f'{path or msgtype}: type {msgtype} is not registered in the typestore')
        start = pos
        names, formats, offsets = [], [], []

        def add(name, fmt, at):
            names.append(name)
            formats.append(fmt)
            offsets.append(at - start)

        for name, (kind, desc) in self.ts.fielddefs[msgtype][1]:
            sub = f'{path}.{name}' if path else name
            if kind == _BASE and desc[0] == 'string':
                n = self.length(sub, desc[1])
                pos = _pad(pos, 4)
                add('#' + name, '<u4', pos)
                add(name, f'S{n + 1}', pos + 4)
                pos += 4 + n + 1
            elif kind == _BASE:
                fmt = PRIMITIVES[desc[0]]
                pos = _pad(pos, min(np.dtype(fmt).itemsize, 8))
                add(name, fmt, pos)
                pos += np.dtype(fmt).itemsize
            elif kind == _NAME:
                dt, end = self.struct(desc, pos, sub)
                add(name, dt, pos)
                pos = end
            else:  # array or sequence
                (ekind, edesc), count = desc
                if kind == _SEQUENCE:
                    k = self.length(sub, count)
                    pos = _pad(pos, 4)
                    add('#' + name, '<u4', pos)
                    pos += 4
                else:
                    k = count
                if k == 0:
                    continue
                if ekind == _BASE:
                    if edesc[0] == 'string':
                        raise LayoutError(f'{sub}: sequences of strings have no fixed layout')
                    fmt = PRIMITIVES[edesc[0]]
                    pos = _pad(pos, min(np.dtype(fmt).itemsize, 8))
                    add(name, (fmt, (k,)), pos)
                    pos += k * np.dtype(fmt).itemsize
                elif any(isinstance(self.lengths.get(p), tuple) for p in self.lengths if p.startswith(sub + '.')):
                    pos = self.distinct_elements(edesc, k, pos, sub, add)
                else:
                    pos = self.elements(edesc, k, pos, sub, add)
        return np.dtype({'names': names, 'formats': formats, 'offsets': offsets,
                         'itemsize': max(pos - start, 0)}), pos

    def distinct_elements(self, msgtype: str, k: int, pos: int, path: str, add) -> int:
        """k elements, each with its own layout (inner lengths that differ, given as one tuple of k per path,
        or padding between elements): fields `name[0]`, `name[1]`, ..."""
        per_element = {p: v for p, v in self.lengths.items() if p.startswith(path + '.') and isinstance(v, tuple)}
        for p, v in per_element.items():
            if len(v) != k:
                raise LayoutError(f'{p}: {len(v)} lengths for {k} elements')
        name = path.rsplit('.', 1)[-1]
        for i in range(k):
            self.lengths.update({p: v[i] for p, v in per_element.items()})
            dt, end = self.struct(msgtype, pos, path)
            add(f'{name}[{i}]', dt, pos)
            pos = end
        self.lengths.update(per_element)
        return pos

    def elements(self, msgtype: str, k: int, pos: int, path: str, add) -> int:
        """k elements of msgtype from `pos` as one subarray: after the first element's leading padding,
        every element must have the same layout and no padding before the next one."""
        first, _ = self.struct(msgtype, pos, path)
        start = pos + _leading_pad(first)
        body, end = self.struct(msgtype, start, path)
        size = end - start
        if size == 0:
            raise LayoutError(f'{path}: elements of {msgtype} are empty')
        if k > 1:
            again, end2 = self.struct(msgtype, end, path)
            if again != body or end2 - end != size:  # padding between elements: each laid out on its own
                return self.distinct_elements(msgtype, k, pos, path, add)
        add(path.rsplit('.', 1)[-1], (body, (k,)), start)
        return start + k * size


@lru_cache(maxsize=512)
def _cached(typestore, msgtype: str, phase: int, lengths: tuple) -> np.dtype:
    builder = _Builder(typestore, dict(lengths))
    dt, _ = builder.struct(msgtype, phase, '')
    unused = set(dict(lengths)) - builder.used
    if unused:
        raise LayoutError(f'{msgtype}: lengths given for fields it does not have: {sorted(unused)}')
    return dt


def record_dtype(typestore, msgtype: str, *, phase: int = 0, lengths: Mapping[str, int] | None = None) -> np.dtype:
    """The CDR layout of `msgtype` starting `phase` bytes past an 8-aligned position (after the encapsulation).

    The dtype's offsets are relative to the message's first byte (its leading padding included);
    its itemsize is the message's length. Cached per (type, phase, lengths).
    """
    key = tuple(sorted((p, tuple(v) if isinstance(v, list) else v) for p, v in (lengths or {}).items()))
    return _cached(typestore, msgtype, int(phase) % 8, key)


def sequence_dtypes(typestore, msgtype: str, *, phase: int, lengths: Mapping[str, int] | None = None
                    ) -> tuple[np.dtype, np.dtype]:
    """(first, later) element dtypes of a sequence of msgtype whose first element starts at `phase`.

    Each includes the padding before its element, so the first element's bytes followed by
    those of an array of the later ones are the sequence's elements (checked: every later
    element has the same layout).
    """
    first = record_dtype(typestore, msgtype, phase=phase, lengths=lengths)
    p1 = (phase + first.itemsize) % 8
    rest = record_dtype(typestore, msgtype, phase=p1, lengths=lengths)
    if (p1 + rest.itemsize) % 8 != p1:
        raise LayoutError(f'{msgtype}: sequence elements do not share one CDR layout from position {phase}')
    return first, rest


def _leading_pad(dt: np.dtype) -> int:
    """Bytes before the first primitive of a (nested) record dtype."""
    if not dt.names:
        return 0
    name = min(dt.names, key=lambda n: dt.fields[n][1])
    sub, offset = dt.fields[name][:2]
    return offset + _leading_pad(sub.base)


ENCAPSULATION = b'\0\x01\0\0'  # CDR little-endian, after which the alignment is counted


def header_record(typestore, msgtype: str, *, stamp: tuple[int, int], frame_id: str, seq: str, n: int) -> np.ndarray:
    """The `header` and the count of sequence `seq` of a message (`std_msgs/Header header` then `X[] seq`)."""
    raw = frame_id.encode()
    rec = np.zeros(1, record_dtype(typestore, msgtype, lengths={'header.frame_id': len(raw), seq: 0}))
    h = rec['header']
    h['stamp']['sec'], h['stamp']['nanosec'] = stamp
    h['#frame_id'], h['frame_id'] = len(raw) + 1, raw
    rec['#' + seq] = n
    return rec


def read_header(typestore, msgtype: str, raw: bytes | memoryview, *, seq: str, what: str
                ) -> tuple[float, str, int, int]:
    """(stamp [s], frame_id, count of `seq`, byte position after the count) of such a message's CDR bytes."""
    from flash_ros.ros.codec import CodecError

    buf = memoryview(raw).cast('B')
    if len(buf) < 4 or bytes(buf[:2]) != ENCAPSULATION[:2]:
        raise CodecError(f'{what}: not a little-endian CDR message ({len(buf)} bytes)')
    empty = record_dtype(typestore, msgtype, lengths={'header.frame_id': 0, seq: 0})
    at = 4 + empty.fields['header'][1] + empty['header'].fields['#frame_id'][1]
    if at + 4 > len(buf):
        raise CodecError(f'{what}: truncated header ({len(buf)} bytes)')
    slen = int(np.frombuffer(buf, '<u4', count=1, offset=at)[0])
    if slen == 0 or at + 4 + slen > len(buf) or buf[at + 4 + slen - 1] != 0:
        raise CodecError(f'{what}: bad frame_id string (length {slen})')
    dt = record_dtype(typestore, msgtype, lengths={'header.frame_id': slen - 1, seq: 0})
    if 4 + dt.itemsize > len(buf):
        raise CodecError(f'{what}: truncated before the element count')
    rec = np.frombuffer(buf, dt, count=1, offset=4)[0]
    try:
        frame_id = bytes(buf[at + 4:at + 3 + slen]).decode()
    except UnicodeDecodeError:
        raise CodecError(f'{what}: frame_id is not UTF-8') from None
    stamp = rec['header']['stamp']
    return int(stamp['sec']) + int(stamp['nanosec']) * 1e-9, frame_id, int(rec['#' + seq]), 4 + dt.itemsize


def leading_pad(typestore, msgtype: str, pos: int, lengths: Mapping[str, int] | None = None) -> int:
    """Padding bytes before msgtype's first field when it starts at stream position `pos` (after the encapsulation)."""
    return _leading_pad(record_dtype(typestore, msgtype, phase=pos % 8, lengths=lengths))


def fill_counts(records: np.ndarray) -> None:
    """Set every count field (`#s`) of records of a `record_dtype` to what the layout holds (in place).

    A string's count is its bytes with the NUL; a sequence's its number of elements (0 if it has none).
    """
    dt = records.dtype
    for name in dt.names:
        sub = dt.fields[name][0]
        if name.startswith('#'):
            target = dt.fields[name[1:]][0] if name[1:] in dt.names else None
            if target is None:  # no elements, or elements of their own layouts (`s[0]`, `s[1]`, ...)
                records[name] = sum(n.startswith(name[1:] + '[') for n in dt.names)
            elif target.kind == 'S':
                records[name] = target.itemsize
            else:
                records[name] = target.shape[0]
        elif sub.base.names is not None:
            fill_counts(records[name])


def offset_of(dt: np.dtype, path: str) -> int:
    """Byte offset of a (dotted, nested) field's first byte of data in a record dtype (after its padding);
    of the first element for a sequence."""
    offset = 0
    for part in path.split('.'):
        sub, at = dt.fields[part][:2]
        offset += at
        dt = sub.base
    return offset + _leading_pad(dt)
