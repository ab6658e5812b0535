"""NGSIM trajectory reader: raw 18-column text, the US DOT portal CSV and partial CSVs, to SI map-frame tracks.

Why one reader: the converter, training, evaluation and tests all start from NGSIM rows, and
every one of them must see the same numbers (same frame, same reference point, same smoothing).

What it does, in order:
1. Streams the file (plain or gzip) in chunks of complete lines, so memory stays bounded by the
   compact parsed columns (about 50 bytes a row), never by the text. Each chunk is parsed by
   numpy's C `loadtxt`; a chunk that fails falls back to a line-by-line parse that names the
   exact `file:line: reason` (strict mode raises at the first bad row, lenient mode skips it).
2. Checks every row: column count, numbers, integral ids, finite positions, frames strictly
   increasing per (period, vehicle) in file order (a repeat is a duplicated (vehicle, frame),
   a smaller one goes backwards). These checks are vectorised over the chunk and carried
   across chunks with one entry per vehicle. With `sort=True` rows may come in any order and
   only repeated (period, vehicle, frame) keys are errors.
3. Converts to the project's map frame (metres, REP-103): x = 0.3048 Local_Y,
   y = -0.3048 Local_X, and moves NGSIM's front centre half a length back along the heading.
4. Derives heading, velocity and acceleration causally from the recorded positions, per
   contiguous track segment (`flash_ros.data.kinematics`): what a live tracker would have
   published at each stamp, from the rows up to it (velocity = the last-frame difference).
   NGSIM's own v_Vel / v_Acc are not used (noisy or clipped, and smoothed at the source).
   x, y are the recorded front centre moved half a length back along that heading.
"""

from __future__ import annotations

import csv
import gzip
import io
import queue
import re
import threading
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flash_ros.data.kinematics import (  # noqa: F401  (re-exported: part of the reader's API)
    FRAME_DT,
    MAX_YAW,
    derive_kinematics,
    segments,
)
from flash_ros.frame import OBJECT_DTYPE, Frame, ObjectClass

FT = 0.3048  #: metres per foot

#: Reader output: one row per (period, vehicle, frame), SI units, map frame, vehicle centre.
TRACK_DTYPE = np.dtype([
    ('period', '<i4'), ('vehicle', '<i4'), ('frame', '<i4'),
    ('t', '<f8'),
    ('x', '<f8'), ('y', '<f8'),
    ('yaw', '<f8'),
    ('vx', '<f8'), ('vy', '<f8'),
    ('speed', '<f8'), ('accel', '<f8'),
    ('length', '<f4'), ('width', '<f4'),
    ('cls', 'u1'),
    ('lane', '<i2'),
])

#: The 18 columns of the raw US DOT text files (no header, whitespace separated).
RAW_COLUMNS = (
    'Vehicle_ID', 'Frame_ID', 'Total_Frames', 'Global_Time', 'Local_X', 'Local_Y', 'Global_X', 'Global_Y',
    'v_Length', 'v_Width', 'v_Class', 'v_Vel', 'v_Acc', 'Lane_ID', 'Preceding', 'Following',
    'Space_Headway', 'Time_Headway',
)

#: Columns every file must have.
REQUIRED = ('Vehicle_ID', 'Frame_ID', 'Local_X', 'Local_Y')
#: Optional numeric columns the reader uses.
OPTIONAL = ('Global_Time', 'v_Length', 'v_Width', 'v_Class', 'Lane_ID', 'Ego')
#: Text columns: Period splits recordings; Location (portal CSV) names the site of a row.
TEXT_COLUMNS = ('Period', 'Location')

#: Defaults for a file without vehicle size or class (an NGSIM auto: median length and width).
DEFAULT_LENGTH_M = 4.6
DEFAULT_WIDTH_M = 1.8
DEFAULT_CLASS = int(ObjectClass.CAR)

#: Portal CSV `Location` value of each site.
LOCATIONS = {'us101': 'us-101', 'i80': 'i-80'}

CHUNK_BYTES = 8 << 20


class NgsimError(ValueError):
    """A bad NGSIM file or row; the message starts with `file:line:`."""


@dataclass
class Tracks:
    """Everything read from one file.

    `rows` are TRACK_DTYPE sorted by (period, vehicle, frame). `periods[i]` names period i
    (the Period column's text, or '' for a file without one). `skipped` counts rows lenient
    mode dropped, `errors` keeps the first messages. `lane_source` says where `lane` came
    from: 'file' (Lane_ID), 'map' (RoadMap.lane_at) or 'none' (0 everywhere: no map given).
    """

    rows: np.ndarray
    source: str
    site: str | None = None
    periods: list[str] = field(default_factory=lambda: [''])
    skipped: int = 0
    errors: list[str] = field(default_factory=list)
    lane_source: str = 'file'
    columns: tuple[str, ...] = ()
    #: Vehicle ids flagged by an `Ego` column (the real US-101 ego scenes), else empty.
    egos: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    #: '' or how leaders were added to the rows (`data.leaders.with_leaders`).
    leaders: str = ''

    def __len__(self) -> int:
        return len(self.rows)

    def vehicles(self) -> np.ndarray:
        """Distinct (period, vehicle) keys as a structured array."""
        return np.unique(self.rows[['period', 'vehicle']])


# --------------------------------------------------------------------------- parsing

_NUMERIC = REQUIRED + OPTIONAL


def _canon(name: str) -> str:
    return re.sub(r'[^a-z0-9]', '', name.strip().strip('"').lower())


_CANON = {_canon(c): c for c in RAW_COLUMNS + OPTIONAL + TEXT_COLUMNS}


@dataclass
class _Layout:
    """Where each used column sits in a row, and how rows are delimited."""

    delimiter: str | None  # None = whitespace
    ncols: int
    numeric: dict[str, int]  # column name -> index
    text: dict[str, int]
    names: tuple[str, ...]
    header_lines: int


def _open(path: Path):
    if not path.exists():
        raise NgsimError(f'{path}:0: file not found')
    if path.is_dir():
        raise NgsimError(f'{path}:0: is a directory, not an NGSIM file')
    with open(path, 'rb') as fh:
        magic = fh.read(2)
    return gzip.open(path, 'rb') if magic == b'\x1f\x8b' else open(path, 'rb')


def _layout(path: Path, first: bytes) -> _Layout:
    """Recognise the format from the first line: a header names the columns, else raw 18 columns."""
    line = first.decode('utf-8', 'replace').strip().lstrip('\ufeff')
    if not line:
        raise NgsimError(f'{path}:1: empty first line (expected a header or an 18-column row)')
    delimiter = ',' if ',' in line else None
    cells = line.split(delimiter)
    has_header = any(_canon(c) in _CANON for c in cells)
    if has_header:
        names = tuple(_CANON.get(_canon(c), c.strip()) for c in cells)
        missing = [c for c in REQUIRED if c not in names]
        if missing:
            raise NgsimError(f'{path}:1: header lacks required column(s) {", ".join(missing)} (has {", ".join(names)})')
        dup = {n for n in names if names.count(n) > 1 and n in _CANON.values()}
        if dup:
            raise NgsimError(f'{path}:1: header names column(s) {", ".join(sorted(dup))} twice')
        numeric = {n: i for i, n in enumerate(names) if n in _NUMERIC}
        text = {n: i for i, n in enumerate(names) if n in TEXT_COLUMNS}
        return _Layout(delimiter, len(names), numeric, text, names, 1)
    if delimiter == ',':
        raise NgsimError(f'{path}:1: a CSV needs a header naming its columns (got {line[:60]!r})')
    if len(cells) != len(RAW_COLUMNS):
        raise NgsimError(f'{path}:1: expected {len(RAW_COLUMNS)} whitespace-separated columns '
                         f'(raw NGSIM format) or a header, got {len(cells)}')
    numeric = {n: RAW_COLUMNS.index(n) for n in _NUMERIC if n in RAW_COLUMNS}
    return _Layout(None, len(RAW_COLUMNS), numeric, {}, RAW_COLUMNS, 0)


def _chunks(fh, size: int = CHUNK_BYTES) -> Iterator[bytes]:
    """Yield blocks of complete lines (the last one may lack its newline)."""
    rest = b''
    while True:
        block = fh.read(size)
        if not block:
            if rest:
                yield rest
            return
        block = rest + block
        cut = block.rfind(b'\n') + 1
        if cut == 0:
            rest = block
            continue
        rest = block[cut:]
        yield block[:cut]


def _prefetch(stream: Iterator[bytes], depth: int = 2) -> Iterator[bytes]:
    """Run `stream` (file reading and gzip inflation, which release the GIL) in a thread, `depth` blocks ahead.

    Bounded: at most `depth` blocks wait in the queue. An exception in the thread is re-raised
    in the consumer at the point of the stream where it happened.
    """
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work():
        try:
            for block in stream:
                if not put(block):
                    return
            put(done)
        except BaseException as exc:  # handed to the consumer
            put(exc)

    thread = threading.Thread(target=work, name='ngsim-reader', daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        thread.join()


class _Parser:
    """Turns chunks of text into columns, with exact line numbers for every rejected row."""

    def __init__(self, path: Path, layout: _Layout, strict: bool, site: str | None):
        self.path = path
        self.layout = layout
        self.strict = strict
        self.site = site
        self.skipped = 0
        self.errors: list[str] = []
        self.num_names = list(layout.numeric)
        self.usecols = [layout.numeric[n] for n in self.num_names]
        self.text_names = list(layout.text)

    def fail(self, line: int, reason: str) -> None:
        msg = f'{self.path}:{line}: {reason}'
        if self.strict:
            raise NgsimError(msg)
        self.skipped += 1
        if len(self.errors) < 20:
            self.errors.append(msg)

    def parse(self, chunk: bytes, first_line: int) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
        """Numeric (n, k) float64, text columns, and the file line number of each row."""
        lay = self.layout
        n_lines = chunk.count(b'\n') + (0 if chunk.endswith(b'\n') else 1)
        if lay.delimiter == ',':
            ok = self._comma_counts_ok(chunk, n_lines)
        else:
            ok = True
        if ok:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter('error')
                    # whitespace rows: parse every column so loadtxt itself enforces one column count
                    # for all rows (with usecols it would not); CSV rows: commas were counted above
                    num = np.loadtxt(io.BytesIO(chunk), delimiter=lay.delimiter,
                                     usecols=self.usecols if lay.delimiter else None,
                                     comments=None, ndmin=2, dtype=np.float64, quotechar='"')
                    if lay.delimiter is None:
                        if num.shape[1] != lay.ncols:
                            raise ValueError('column count')
                        num = num[:, self.usecols]
                    text = {n: np.loadtxt(io.BytesIO(chunk), delimiter=lay.delimiter, usecols=[lay.text[n]],
                                          comments=None, ndmin=1, dtype='U32', quotechar='"')
                            for n in self.text_names}
            except (ValueError, UserWarning):
                ok = False
            else:
                ok = num.shape[0] == n_lines
        if ok:
            lines = np.arange(first_line, first_line + n_lines, dtype=np.int64)
            return num, {k: np.char.strip(v) for k, v in text.items()}, lines
        return self._slow(chunk, first_line)

    def _comma_counts_ok(self, chunk: bytes, n_lines: int) -> bool:
        """Every line has ncols - 1 commas and no quotes (quoted cells go to the line-by-line parser)."""
        if b'"' in chunk:
            return False
        b = np.frombuffer(chunk, np.uint8)
        ends = np.flatnonzero(b == 10)
        if not chunk.endswith(b'\n'):
            ends = np.r_[ends, b.size]
        per_line = np.diff(np.r_[0, np.searchsorted(np.flatnonzero(b == 44), ends)])
        return per_line.size == n_lines and bool(np.all(per_line == self.layout.ncols - 1))

    def _slow(self, chunk: bytes, first_line: int):
        """Line-by-line parse of a chunk that failed the fast path: names each bad line."""
        lay = self.layout
        rows, texts, lines = [], {n: [] for n in self.text_names}, []
        for k, raw in enumerate(chunk.split(b'\n')):
            lineno = first_line + k
            if k == chunk.count(b'\n') and not raw:
                break  # after the final newline
            s = raw.decode('utf-8', 'replace').strip()
            if not s:
                self.fail(lineno, 'empty line')
                continue
            if lay.delimiter == ',':
                cells = [c.strip() for c in next(csv.reader([s]))]  # quoted fields may hold commas
            else:
                cells = s.split()
            if len(cells) != lay.ncols:
                self.fail(lineno, f'expected {lay.ncols} columns, got {len(cells)} (truncated or malformed row)')
                continue
            vals = []
            for name, j in zip(self.num_names, self.usecols, strict=True):
                try:
                    vals.append(_number(cells[j]))
                except ValueError:
                    what = repr(cells[j]) if cells[j] else 'an empty field'
                    self.fail(lineno, f'column {j + 1} ({name}) is not a number: {what}')
                    break
            else:
                rows.append(vals)
                for n in self.text_names:
                    texts[n].append(cells[lay.text[n]])
                lines.append(lineno)
        num = np.array(rows, dtype=np.float64).reshape(-1, len(self.num_names))
        return num, {n: np.array(v, dtype='U32') for n, v in texts.items()}, np.array(lines, dtype=np.int64)


_THOUSANDS = re.compile(r'[-+]?\d{1,3}(,\d{3})+(\.\d*)?')


def _number(cell: str) -> float:
    """float of a cell; also '1,118,846,979,000' (a spreadsheet export's thousands separators)."""
    try:
        return float(cell)
    except ValueError:
        if _THOUSANDS.fullmatch(cell):
            return float(cell.replace(',', ''))
        raise


def _check_values(p: _Parser, cols: dict[str, np.ndarray], lines: np.ndarray) -> np.ndarray:
    """Row validity mask: integral ids / frames, finite positions and sizes (vectorised)."""
    bad_reason = np.full(lines.size, '', dtype=object)
    for name in ('Vehicle_ID', 'Frame_ID', 'v_Class', 'Lane_ID'):
        if name in cols:
            v = cols[name]
            bad = ~np.isfinite(v) | (v != np.round(v)) | (v < 0) | (np.abs(v) > 2 ** 31 - 1)
            if name == 'Frame_ID':
                bad |= v < 0
            bad_reason[bad & (bad_reason == '')] = f'{name} must be a non-negative integer'
    for name in ('Local_X', 'Local_Y', 'Global_Time'):
        if name in cols:
            bad = ~np.isfinite(cols[name])
            bad_reason[bad & (bad_reason == '')] = f'{name} is not finite'
    for name in ('v_Length', 'v_Width'):
        if name in cols:
            v = cols[name]
            bad = ~np.isfinite(v) | (v <= 0)
            bad_reason[bad & (bad_reason == '')] = f'{name} must be a positive length'
    bad_idx = np.flatnonzero(bad_reason != '')
    for i in bad_idx:  # only bad rows: strict stops at the first
        p.fail(int(lines[i]), f'{bad_reason[i]}: {cols_repr(cols, i)}')
    return bad_reason == ''


def cols_repr(cols: dict[str, np.ndarray], i: int) -> str:
    return ', '.join(f'{k}={cols[k][i]:g}' for k in ('Vehicle_ID', 'Frame_ID') if k in cols)


class _OrderCheck:
    """Frames must strictly increase per (period, vehicle) in file order, across chunks.

    A row is accepted iff its frame exceeds every earlier frame of its key, which is the
    same as "exceeds the last accepted one" (accepted frames are increasing), so lenient
    mode can drop rows without a sequential loop: a running maximum per key does it.
    """

    def __init__(self, parser: _Parser):
        self.p = parser
        self.last: dict[tuple[int, int], tuple[int, int]] = {}  # key -> (max frame, its line)

    def __call__(self, period: np.ndarray, vehicle: np.ndarray, frame: np.ndarray, lines: np.ndarray) -> np.ndarray:
        n = frame.size
        if n == 0:
            return np.ones(0, bool)
        packed = np.unique((period.astype(np.int64) << 32) | vehicle.astype(np.int64))
        prev_keys = [k for k in zip((packed >> 32).tolist(), (packed & 0xFFFFFFFF).tolist(), strict=True)
                     if k in self.last]
        # pseudo rows carrying the previous chunks' maximum of each key
        pp = np.array([k[0] for k in prev_keys], np.int64)
        pv = np.array([k[1] for k in prev_keys], np.int64)
        pf = np.array([self.last[k][0] for k in prev_keys], np.int64)
        pl = np.array([self.last[k][1] for k in prev_keys], np.int64)
        all_p = np.r_[pp, period].astype(np.int64)
        all_v = np.r_[pv, vehicle].astype(np.int64)
        all_f = np.r_[pf, frame].astype(np.int64)
        all_l = np.r_[pl, lines]
        pos = np.r_[np.full(pp.size, -1), np.arange(n)]  # pseudo rows first in file order
        order = np.lexsort((pos, all_v, all_p))
        sp, sv, sf = all_p[order], all_v[order], all_f[order]
        group_start = np.r_[True, (sp[1:] != sp[:-1]) | (sv[1:] != sv[:-1])]
        gid = np.cumsum(group_start) - 1
        span = int(all_f.max() - all_f.min()) + 2
        shifted = gid * span + (sf - all_f.min())
        runmax = np.maximum.accumulate(shifted)
        prev_max = np.r_[-1, runmax[:-1]]
        prev_max = np.where(group_start, -1, prev_max)
        ok_sorted = shifted > prev_max
        # line of the row holding the previous maximum, for the message
        holder = np.where(shifted == runmax, np.arange(order.size), -1)
        holder = np.maximum.accumulate(holder)
        prev_holder = np.r_[-1, holder[:-1]]
        ok = np.empty(order.size, bool)
        ok[order] = ok_sorted
        ok_rows = ok[pp.size:]
        if not ok_rows.all():
            prev_line = np.empty(order.size, np.int64)
            prev_line[order] = np.where(prev_holder >= 0, all_l[order][np.maximum(prev_holder, 0)], 0)
            prev_frame = np.empty(order.size, np.int64)
            prev_frame[order] = np.where(group_start, -1, prev_max - gid * span + all_f.min())
            bad = np.flatnonzero(~ok_rows)
            bad = bad[np.argsort(lines[bad], kind='stable')]
            for i in bad:
                j = i + pp.size
                what = 'duplicated (vehicle, frame)' if prev_frame[j] == frame[i] else 'frame goes backwards'
                self.p.fail(int(lines[i]), f'{what}: vehicle {vehicle[i]} frame {frame[i]} after frame '
                                           f'{prev_frame[j]} at line {prev_line[j]}')
        # carry the maximum of each key to the next chunk
        last_in_group = np.r_[group_start[1:], True]
        for k in np.flatnonzero(last_in_group):
            key = (int(sp[k]), int(sv[k]))
            h = holder[k]
            self.last[key] = (int(runmax[k] - gid[k] * span + all_f.min()), int(all_l[order][h]))
        return ok_rows


# --------------------------------------------------------------------------- reader

def read_ngsim(path: str | Path, *, site: str | None = None, strict: bool = True, roadmap=None,
               sort: bool = False, chunk_bytes: int = CHUNK_BYTES) -> Tracks:
    """Read one NGSIM file into SI map-frame tracks; see the module docstring.

    `site` ('us101' or 'i80') keeps only that site's rows of a portal CSV (Location column)
    and, when Lane_ID is missing, loads `RoadMap.for_site(site)` to derive lanes; `roadmap`
    overrides that map. Strict mode raises `NgsimError` at the first bad row; lenient mode
    skips bad rows and reports them in `Tracks.skipped` / `Tracks.errors`.
    `sort=True` accepts a file whose rows are in any order (e.g. a shuffled portal export):
    instead of "frames increase per vehicle in file order" it only checks, after sorting, that
    no (period, vehicle, frame) occurs twice (the later line is the one reported / skipped).
    """
    path = Path(path)
    if site is not None and site not in LOCATIONS:
        raise NgsimError(f'{path}:0: unknown site {site!r} (expected one of {", ".join(LOCATIONS)})')
    parts: list[dict[str, np.ndarray]] = []
    period_names: dict[str, int] = {}
    with _open(path) as fh:
        try:
            first = fh.readline()
        except (OSError, EOFError) as exc:
            raise NgsimError(f'{path}:1: cannot read: {exc}') from None
        if not first.strip():
            raise NgsimError(f'{path}:1: empty file (no header and no rows)')
        layout = _layout(path, first)
        parser = _Parser(path, layout, strict, site)
        order = None if sort else _OrderCheck(parser)
        line = 1 if layout.header_lines else 0
        blocks = _prefetch(_chunks(fh, chunk_bytes))
        stream = blocks if layout.header_lines else _prepend(first, blocks)
        try:
            for chunk in stream:
                num, text, lines = parser.parse(chunk, line + 1)
                line += chunk.count(b'\n') + (0 if chunk.endswith(b'\n') else 1)
                part = _accept(parser, order, layout, num, text, lines, period_names)
                if part is not None:
                    parts.append(part)
        except (OSError, EOFError, gzip.BadGzipFile) as exc:
            # `line` rows were read completely; the failure is at the next one
            raise NgsimError(f'{path}:{line + 1}: cannot read (corrupt or truncated file?): {exc}') from None
        finally:
            blocks.close()  # stops the reader thread before the file closes (also on a strict-mode error)
    if not parts or sum(p['vehicle'].size for p in parts) == 0:
        raise NgsimError(f'{path}:{line}: no valid rows' + (f' (skipped {parser.skipped})' if parser.skipped else ''))
    cols = {}
    for k in list(parts[0]):  # concatenate column by column, freeing the chunks as we go (peak memory)
        cols[k] = np.concatenate([p.pop(k) for p in parts])
    del parts
    if sort:
        _drop_duplicates(parser, cols)
    ego = cols.pop('Ego', None)
    egos = np.unique(cols['vehicle'][ego > 0]).astype(np.int64) if ego is not None else np.zeros(0, np.int64)
    rows, lane_source = _to_rows(cols, layout, site, roadmap, path)
    names = sorted(period_names, key=period_names.get) or ['']
    return Tracks(rows=rows, source=str(path), site=site, periods=names, skipped=parser.skipped,
                  errors=parser.errors, lane_source=lane_source, columns=layout.names, egos=egos)


def _prepend(first: bytes, stream: Iterator[bytes]) -> Iterator[bytes]:
    """Put the first (already read) data line back in front of the chunk stream."""
    buffered = first
    for chunk in stream:
        if buffered is not None:
            chunk = buffered + chunk
            buffered = None
        yield chunk
    if buffered is not None:
        yield buffered


def _accept(parser: _Parser, order: _OrderCheck | None, layout: _Layout, num: np.ndarray, text: dict[str, np.ndarray],
            lines: np.ndarray, period_names: dict[str, int]) -> dict[str, np.ndarray] | None:
    """Validate one parsed chunk and keep its accepted rows as compact columns."""
    if num.shape[0] == 0:
        return None
    cols = {n: num[:, i] for i, n in enumerate(parser.num_names)}
    keep = np.ones(lines.size, bool)
    if 'Location' in text and parser.site is not None:
        keep &= np.char.lower(text['Location']) == LOCATIONS[parser.site]
    sub = {k: v[keep] for k, v in cols.items()}
    ok = _check_values(parser, sub, lines[keep])
    keep[np.flatnonzero(keep)[~ok]] = False
    if 'Period' in text:
        labels = text['Period']
    elif 'Location' in text and 'Global_Time' in cols:
        # the portal CSV concatenates a site's recordings and reuses vehicle ids: the recording
        # start (Global_Time of frame 1, to the minute) tells them apart
        start = cols['Global_Time'] - 100.0 * (cols['Frame_ID'] - 1)
        labels = np.char.add(np.char.lower(text['Location']),
                             np.char.add('@', np.round(start / 60000.0).astype(np.int64).astype(str)))
    else:
        labels = None
    period = np.zeros(lines.size, np.int32)
    if labels is not None and keep.any():  # name only the recordings of kept rows
        uniq, inv = np.unique(labels[keep], return_inverse=True)
        for u in uniq:
            period_names.setdefault(str(u), len(period_names))
        period[keep] = np.array([period_names[str(u)] for u in uniq], np.int32)[inv]
    idx = np.flatnonzero(keep)
    vehicle = cols['Vehicle_ID'][idx].astype(np.int64)
    frame = cols['Frame_ID'][idx].astype(np.int64)
    if order is not None:
        idx = idx[order(period[idx].astype(np.int64), vehicle, frame, lines[idx])]
    out = {'period': period[idx], 'vehicle': cols['Vehicle_ID'][idx].astype(np.int32),
           'frame': cols['Frame_ID'][idx].astype(np.int32),
           'local_x': cols['Local_X'][idx], 'local_y': cols['Local_Y'][idx]}
    for name in OPTIONAL:
        if name in cols:
            out[name] = cols[name][idx].astype(_COMPACT.get(name, np.float64))
    if order is None:
        out['line'] = lines[idx]
    return out


def _drop_duplicates(parser: _Parser, cols: dict[str, np.ndarray]) -> None:
    """sort=True: a (period, vehicle, frame) seen twice is an error at its later line (vectorised)."""
    line = cols.pop('line')
    order = np.lexsort((line, cols['frame'], cols['vehicle'], cols['period']))
    p, v, f = cols['period'][order], cols['vehicle'][order], cols['frame'][order]
    dup = np.r_[False, (p[1:] == p[:-1]) & (v[1:] == v[:-1]) & (f[1:] == f[:-1])]
    if not dup.any():
        return
    first_line = line[order][np.maximum.accumulate(np.where(~dup, np.arange(dup.size), 0))]
    bad = np.flatnonzero(dup)
    for i in bad[np.argsort(line[order][bad], kind='stable')]:
        parser.fail(int(line[order][i]), f'duplicated (vehicle, frame): vehicle {v[i]} frame {f[i]} '
                                         f'also at line {first_line[i]}')
    keep = np.ones(line.size, bool)
    keep[order[bad]] = False
    for k in cols:
        cols[k] = cols[k][keep]


#: Storage types of the optional columns between parsing and conversion (bounded memory per row).
_COMPACT = {'v_Length': np.float32, 'v_Width': np.float32, 'v_Class': np.uint8, 'Lane_ID': np.int16,
            'Ego': np.uint8}


def _to_rows(cols: dict[str, np.ndarray], layout: _Layout, site: str | None, roadmap, path: Path):
    """Sort by (period, vehicle, frame) and convert; each parsed column is freed once used (peak memory)."""
    order = np.lexsort((cols['frame'], cols['vehicle'], cols['period']))
    n = order.size
    rows = np.zeros(n, TRACK_DTYPE)
    for src, dst in (('period', 'period'), ('vehicle', 'vehicle'), ('frame', 'frame')):
        rows[dst] = cols.pop(src)[order]
    if 'Global_Time' in cols:
        rows['t'] = cols.pop('Global_Time')[order] / 1000.0
    else:
        rows['t'] = (rows['frame'].astype(np.float64) - 1.0) * FRAME_DT
    rows['length'] = cols.pop('v_Length')[order] * FT if 'v_Length' in cols else DEFAULT_LENGTH_M
    rows['width'] = cols.pop('v_Width')[order] * FT if 'v_Width' in cols else DEFAULT_WIDTH_M
    rows['cls'] = cols.pop('v_Class')[order] if 'v_Class' in cols else DEFAULT_CLASS
    lane_ids = cols.pop('Lane_ID')[order] if 'Lane_ID' in cols else None
    fx = FT * cols.pop('local_y')[order]
    fy = -FT * cols.pop('local_x')[order]
    del order
    derive_kinematics(rows, fx, fy)
    if lane_ids is not None:
        rows['lane'] = lane_ids
        return rows, 'file'
    if roadmap is None and site is not None:
        try:
            from flash_ros.map.roadmap import RoadMap
        except ImportError as exc:
            raise NgsimError(f'{path}:0: no Lane_ID column and the site map cannot be loaded: {exc}') from None
        roadmap = RoadMap.for_site(site)
    if roadmap is None:
        rows['lane'] = 0
        return rows, 'none'
    rows['lane'] = lanes_from_map(roadmap, fx, fy, rows['yaw'])
    return rows, 'map'


def lanes_from_map(roadmap, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """NGSIM lane number at each pose from `roadmap.lane_at` (0 where off the map).

    The reader passes the *front* centre, as NGSIM assigns Lane_ID by the front centre
    (a lane change switches Lane_ID when the front crosses the line).
    """
    idx = np.asarray(roadmap.lane_at(x, y, yaw), dtype=np.int64)
    numbers = np.array([lane.number for lane in roadmap.lanes] + [0], dtype=np.int16)
    return numbers[np.where(idx >= 0, idx, len(roadmap.lanes))]


# --------------------------------------------------------------------------- frames

def objects_of(rows: np.ndarray) -> np.ndarray:
    """TRACK_DTYPE rows -> OBJECT_DTYPE rows (float32 wire precision)."""
    out = np.zeros(rows.size, OBJECT_DTYPE)
    out['id'] = rows['vehicle']
    for k in ('x', 'y', 'yaw', 'vx', 'vy', 'length', 'width'):
        out[k] = rows[k]
    out['class'] = rows['cls']
    return out


def frame_groups(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row order by (period, frame, vehicle) and the start of each frame group in that order."""
    order = np.lexsort((rows['vehicle'], rows['frame'], rows['period']))
    p, f = rows['period'][order], rows['frame'][order]
    starts = np.flatnonzero(np.r_[True, (p[1:] != p[:-1]) | (f[1:] != f[:-1])]) if order.size else np.zeros(0, int)
    return order, starts


def frames(rows: np.ndarray) -> Iterator[Frame]:
    """One Frame per (period, frame), in time order; stamp = t, objects sorted by id."""
    order, starts = frame_groups(rows)
    objects = objects_of(rows)[order]  # 37-byte rows: cheaper to reorder than the 87-byte tracks
    t = rows['t'][order]
    ends = np.r_[starts[1:], order.size]
    for s, e in zip(starts, ends, strict=True):
        yield Frame(stamp=float(t[s]), objects=objects[s:e])
