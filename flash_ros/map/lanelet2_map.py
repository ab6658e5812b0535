"""Lanelet2 maps (`.osm`, Autoware's `lanelet2_map.osm`): reader into `Lane`s, and a small writer for built maps.

Read with the `lanelet2` library (1.2.3): every lanelet a vehicle may pass (the library's German
vehicle traffic rules: subtype road / highway / ..., `one_way`, `participant:*`) becomes a lane in
its own direction (a lanelet with `one_way=no` gives two lanes, one per direction). The lane graph
is the library's routing graph with those rules:

- successors / predecessors: `following` / `previous` (no lane changes), so forks and merges are
  found by topology (flash_ros.map.goals);
- left / right neighbours: `left` / `right`, the lanelets a vehicle may change into (a shared
  dashed boundary allows it, a solid one does not).

Coordinates follow Autoware: a node's `local_x` / `local_y` tags are its map-frame position and
`ele` its height; where the nodes carry them they are used. Otherwise lat/lon are projected with
the configured projector and origin (`PROJECTORS`, named as Autoware's `map_projector_info`).
Optional lanelet tags of flash_ros's own maps: `lane_type` (an OpenDRIVE lane type such as onRamp,
offRamp, entry, exit, HOV; default driving) and `ngsim_lane_id` (default: 1 + the lanes to its left).
"""

from __future__ import annotations

import tempfile
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

from flash_ros.config import PROJECTORS, REFUSED, check_projector  # noqa: F401 - the reader's API

#: spacing of the centre-line samples before simplification (to 1 cm) [m]
CENTRE_STEP = 1.0
#: Lanelet lane_type values accepted (the OpenDRIVE types flash_ros.map.goals understands).
LANE_TYPES = ('driving', 'entry', 'exit', 'onRamp', 'offRamp', 'connectingRamp', 'HOV', 'bus', 'taxi')


def _projector(projector: str, lat: float, lon: float):
    from lanelet2.io import Origin
    from lanelet2.projection import LocalCartesianProjector, UtmProjector

    if projector in ('LocalCartesianUTM', 'UTM'):
        return UtmProjector(Origin(lat, lon))
    # 'Local' reads local_x / local_y; lanelet2 still projects lat/lon on loading (the result is replaced)
    return LocalCartesianProjector(Origin(lat, lon))


def _float_tag(attrs, key: str, where: str, error) -> float | None:
    if key not in attrs:
        return None
    text = attrs[key]
    try:
        value = float(text)
    except ValueError:
        raise error(f'{where}: {key} {text!r} is not a number') from None
    if not np.isfinite(value):
        raise error(f'{where}: {key} {text!r} is not finite')
    return value


def _local_coordinates(path: Path, source: str, error) -> dict[int, tuple[float, float, float | None]] | None:
    """{node id: (local_x, local_y, ele or None)} when the nodes carry local_x / local_y, None when none does.

    One frame per map: a map where some nodes carry them and others do not is refused, naming a node.
    """
    from lxml import etree

    try:
        root = etree.parse(str(path)).getroot()
    except Exception as exc:
        raise error(f'{source}: not readable XML: {exc}') from None
    nodes = root.findall('node')
    if not nodes:
        raise error(f'{source}: the map has no nodes')
    out: dict[int, tuple[float, float, float | None]] = {}
    without = []
    for node in nodes:
        tags = {t.attrib.get('k'): t.attrib.get('v') for t in node.findall('tag')}
        where = f"{source}: node {node.attrib.get('id')}"
        if 'local_x' not in tags and 'local_y' not in tags:
            without.append(node.attrib.get('id'))
            continue
        x, y = _float_tag(tags, 'local_x', where, error), _float_tag(tags, 'local_y', where, error)
        if x is None or y is None:
            have, miss = ('local_x', 'local_y') if y is None else ('local_y', 'local_x')
            raise error(f'{where}: has {have} without {miss}')
        try:
            out[int(node.attrib['id'])] = (x, y, _float_tag(tags, 'ele', where, error))
        except (KeyError, ValueError):
            raise error(f"{where}: the node id is not an integer") from None
    if not out:
        return None
    if without:
        raise error(f'{source}: node {without[0]} has no local_x / local_y while {len(out)} other nodes do '
                    f'({len(without)} nodes without): one frame per map')
    return out


@contextmanager
def _placed_copy(path: Path, local: dict, projector):
    """A copy of the map whose lat/lon are its local_x / local_y (less their mean) reverse-projected.

    lanelet2's loader orients each lanelet's bounds by their projected geometry, so the geometry it sees
    must be the map frame's (placeholder or inconsistent lat/lon, common with Autoware's Local
    projector, would flip bounds).
    """
    from lanelet2.core import BasicPoint3d
    from lxml import etree

    root = etree.parse(str(path)).getroot()
    x0, y0 = np.mean([v[:2] for v in local.values()], axis=0)  # near the projector's origin (UTM-size values)
    for node in root.findall('node'):
        x, y, _ = local[int(node.attrib['id'])]
        gps = projector.reverse(BasicPoint3d(x - x0, y - y0, 0.0))
        node.attrib['lat'], node.attrib['lon'] = repr(gps.lat), repr(gps.lon)
    with tempfile.TemporaryDirectory(prefix='flash_ros_osm_') as tmp:
        out = Path(tmp) / path.name
        etree.ElementTree(root).write(str(out))
        yield out


def _xy(line) -> np.ndarray:
    return np.array([(p.x, p.y) for p in line], dtype=np.float64).reshape(-1, 2)


def _distance_to_polyline(pts: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 2) to a polyline (m, 2) [m]."""
    if len(line) == 1:
        return np.hypot(*(pts - line[0]).T)
    a, ab = line[:-1], np.diff(line, axis=0)
    ab2 = np.maximum(np.einsum('ij,ij->i', ab, ab), 1e-18)
    out = np.empty(len(pts))
    for i in range(0, len(pts), 256):  # (256, m) blocks
        rel = pts[i:i + 256, None, :] - a[None]
        t = np.clip(np.einsum('nij,ij->ni', rel, ab) / ab2, 0.0, 1.0)
        d = rel - t[..., None] * ab[None]
        out[i:i + 256] = np.sqrt(np.einsum('nij,nij->ni', d, d).min(axis=1))
    return out


def _resample(line: np.ndarray, n: int) -> np.ndarray:
    """n + 1 points at equal fractions of the polyline's arc length."""
    cum = np.r_[0.0, np.cumsum(np.hypot(*np.diff(line, axis=0).T))]
    u = cum[-1] * np.arange(n + 1) / n
    return np.stack([np.interp(u, cum, line[:, 0]), np.interp(u, cum, line[:, 1])], axis=1)


def centre_line(left: np.ndarray, right: np.ndarray, step: float = CENTRE_STEP) -> np.ndarray:
    """Midpoints of the two bounds resampled at the same fractions of their lengths, about `step` m apart.

    Autoware does the same (its fine centre line); lanelet2's own centerline follows the bound with fewer
    nodes where the two differ in density (a tapering lane with a straight 2-node left bound: 0.3 m off).
    """
    length = max(float(np.hypot(*np.diff(b, axis=0).T).sum()) for b in (left, right))
    n = max(int(np.ceil(length / step)), 1)
    return 0.5 * (_resample(left, n) + _resample(right, n))


def _bound_ids(ll) -> str:
    return f'left bound way {ll.leftBound.id}, right bound way {ll.rightBound.id}'


def read_lanelet2(path: str | Path, *, projector: str = 'Local', origin_lat: float = 0.0, origin_lon: float = 0.0,
                  error=ValueError):
    """Lanes (flash_ros.map.roadmap.Lane, map frame) and skipped lanelets of a Lanelet2 file.

    `error` is the exception class raised (RoadMap passes MapError); every message names the file and
    the lanelet, way or node.
    """
    import lanelet2
    import lanelet2.routing as routing
    import lanelet2.traffic_rules as traffic_rules

    from flash_ros.map.roadmap import Lane, _simplify

    source = str(path)
    try:
        check_projector(projector)
    except ValueError as exc:
        raise error(f'{source}: {exc}') from None
    if not (-90.0 <= origin_lat <= 90.0 and -180.0 <= origin_lon <= 180.0):
        raise error(f'{source}: map origin lat {origin_lat}, lon {origin_lon} is outside [-90, 90] x [-180, 180]')
    path = Path(path)
    local = _local_coordinates(path, source, error)
    if local is None and projector == 'Local':
        raise error(f"{source}: map_projector is 'Local' but no node carries local_x / local_y: set "
                    f"map_projector to one of {', '.join(PROJECTORS[1:])} and map_origin_lat / map_origin_lon")
    proj = _projector('LocalCartesian' if local else projector, 0.0 if local else origin_lat,
                      0.0 if local else origin_lon)
    with (_placed_copy(path, local, proj) if local else nullcontext(path)) as readable:
        try:
            lmap, errors = lanelet2.io.loadRobust(str(readable), proj)
        except Exception as exc:  # lanelet2 raises its own types for unreadable files
            raise error(f'{source}: cannot read Lanelet2: {exc}') from None
    if errors:
        more = f' (and {len(errors) - 5} more)' if len(errors) > 5 else ''
        raise error(f"{source}: Lanelet2 reports {len(errors)} error(s): {'; '.join(errors[:5])}{more}")
    for p in lmap.pointLayer:
        if local:
            x, y, z = local[p.id]
            p.x, p.y = x, y
            if z is not None:
                p.z = z
        elif not (np.isfinite(p.x) and np.isfinite(p.y)):
            raise error(f'{source}: node {p.id}: lat/lon project to a non-finite position')
    rules = traffic_rules.create(traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle)
    graph = routing.RoutingGraph(lmap, rules)

    def key(ll) -> tuple[int, bool]:
        return int(ll.id), bool(ll.inverted())

    chosen, skipped = [], []
    for ll in sorted(lmap.laneletLayer, key=lambda x: x.id):
        both = [c for c in (ll, ll.invert()) if rules.canPass(c)]
        if not both:
            attrs = ll.attributes
            why = [f"subtype {attrs['subtype']}" if 'subtype' in attrs else 'no subtype']
            why += [f'{k}={attrs[k]}' for k in sorted(attrs.keys()) if k.startswith('participant')]
            skipped.append(f"{source}: lanelet {ll.id} ({', '.join(why)}: not passable by vehicles)")
        chosen += both
    if not chosen:
        raise error(f'{source}: no lanelet is passable by vehicles ({len(skipped)} lanelets; vehicle lanelets need '
                    "type=lanelet with subtype road or highway)")
    index = {key(ll): i for i, ll in enumerate(chosen)}
    lanes: list[Lane] = []
    for i, ll in enumerate(chosen):
        where = f'{source}: lanelet {ll.id}' + (' (inverted, one_way=no)' if ll.inverted() else '')
        left, right = _xy(ll.leftBound), _xy(ll.rightBound)
        if len(left) < 2 or len(right) < 2:
            raise error(f'{where}: a bound has fewer than 2 nodes ({_bound_ids(ll)})')
        if not (np.isfinite(left).all() and np.isfinite(right).all()):
            raise error(f'{where}: a bound has a non-finite node position ({_bound_ids(ll)})')
        centre = centre_line(left, right)
        keep = np.r_[True, np.hypot(*np.diff(centre, axis=0).T) > 1e-9]
        centre = centre[keep]
        if len(centre) < 2:
            raise error(f'{where}: zero length ({_bound_ids(ll)})')
        width = _distance_to_polyline(centre, left) + _distance_to_polyline(centre, right)
        idx = _simplify(centre, width)
        centre, width = centre[idx], width[idx]
        s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(centre, axis=0).T))]
        attrs = ll.attributes
        ltype = attrs['lane_type'] if 'lane_type' in attrs else 'driving'
        if ltype not in LANE_TYPES:
            raise error(f"{where}: lane_type {ltype!r} is not one of {', '.join(LANE_TYPES)}")
        number = _float_tag(attrs, 'ngsim_lane_id', where, error)
        lanes.append(Lane(index=i, road=str(ll.id), section=0, odr_id=-1 if ll.inverted() else 1, type=ltype,
                          number=int(number) if number is not None else _lanes_left(graph, ll) + 1,
                          centre=centre, s=s, width=width, along=not ll.inverted()))
    for i, ll in enumerate(chosen):
        lane = lanes[i]
        for side in ('left', 'right'):
            nb = getattr(graph, side)(ll)
            if nb is not None and key(nb) in index:
                setattr(lane, side, index[key(nb)])
        for nxt in graph.following(ll, False):
            j = index.get(key(nxt), -1)
            if j >= 0 and j != i and j not in lane.successors:
                lane.successors.append(j)
    for lane in lanes:
        for t in lane.successors:
            if lane.index not in lanes[t].predecessors:
                lanes[t].predecessors.append(lane.index)
    return lanes, skipped


def _lanes_left(graph, ll) -> int:
    """Lanes of the same direction left of `ll` (changeable or not)."""
    n, seen, cur = 0, {ll.id}, ll
    while True:
        nxt = graph.left(cur) or graph.adjacentLeft(cur)
        if nxt is None or nxt.id in seen:
            return n
        seen.add(nxt.id)
        n, cur = n + 1, nxt


# ---------------------------------------------------------------------- writing built maps
class LaneletBuilder:
    """Builds a Lanelet2 map with the lanelet2 API: nodes shared by position, ways, lanelets; writes .osm.

    Ids count from 1 in creation order and the file lists them sorted, so the same calls write the same
    bytes. Nodes carry local_x / local_y (the map frame, Autoware's convention) and ele 0; lat/lon are
    the map frame taken as UTM metres relative to `origin` (lanelet2's UtmProjector), so the file also
    reads with map_projector LocalCartesianUTM and that origin.
    """

    def __init__(self, origin: tuple[float, float] = (0.0, 0.0)):
        from lanelet2.core import LaneletMap

        self.map = LaneletMap()
        self.origin = origin
        self._next = 1
        self._points: dict[tuple[int, int], object] = {}

    def _id(self) -> int:
        self._next += 1
        return self._next - 1

    def point(self, x: float, y: float):
        """The node at (x, y) [m], shared with every way through the same position (to 1 mm)."""
        from lanelet2.core import AttributeMap, Point3d

        k = (int(round(x * 1000.0)), int(round(y * 1000.0)))
        if k not in self._points:
            attrs = AttributeMap({'local_x': f'{x:.4f}', 'local_y': f'{y:.4f}', 'ele': '0.0'})
            self._points[k] = Point3d(self._id(), float(x), float(y), 0.0, attrs)
        return self._points[k]

    def way(self, xy, dashed: bool):
        """A lane line through the points xy (n, 2): dashed (lane change allowed) or solid."""
        from lanelet2.core import AttributeMap, LineString3d

        attrs = AttributeMap({'type': 'line_thin', 'subtype': 'dashed' if dashed else 'solid'})
        return LineString3d(self._id(), [self.point(float(x), float(y)) for x, y in np.asarray(xy)], attrs)

    def lanelet(self, left, right, *, subtype: str = 'highway', **tags):
        """A one-way vehicle lanelet between two ways (in its direction of travel); extra tags as given."""
        from lanelet2.core import AttributeMap, Lanelet

        attrs = {'type': 'lanelet', 'subtype': subtype, 'location': 'nonurban', 'one_way': 'yes',
                 'speed_limit': '100'}
        attrs.update({k: str(v) for k, v in tags.items()})
        ll = Lanelet(self._id(), left, right, AttributeMap(attrs))
        self.map.add(ll)
        return ll

    def write(self, path: str | Path) -> Path:
        import lanelet2
        from lanelet2.io import Origin
        from lanelet2.projection import UtmProjector

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + '.tmp.osm')
        lanelet2.io.write(str(tmp), self.map, UtmProjector(Origin(*self.origin)))
        tmp.replace(path)
        return path
