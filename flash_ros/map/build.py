"""Build the OpenDRIVE maps of the two NGSIM sites in the project's map frame.

The NGSIM trajectories live in a schematic *local* frame (straight parallel
12-ft lanes, Local_X from the left road edge, Local_Y along travel), so the maps
that the predictor must agree with are built in that frame, converted to the map
frame (x = 0.3048 Local_Y, y = -0.3048 Local_X). The layout (lane counts, ramp
positions and angles) follows ``../shared/ngsim/SITES.md`` and the replica's
README; `cad_facts` measures what the real CAD geometry can add (lane spacing
along the road, ramp lengths) so the docs can say where every number came from.

Topology is written the OpenDRIVE 1.7 way: one road per stretch with a constant
lane set, plain road links where one road continues into exactly one other, and
*direct* junctions (1.7, section 10.4) where a ramp merges or diverges without
connecting roads. Every lane carries ``<userData code="ngsim_lane_id">`` so the
loader knows which NGSIM Lane_ID it models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np

#: Feet to metres.
FT = 0.3048
#: Width of every lane of the NGSIM local frame [m] (12 ft).
LANE_W = 12.0 * FT
#: Angle of the replica's straight ramps to the main road [rad].
RAMP_ANGLE = math.radians(6.0)

#: Main-road extension before the study-area entry and after its end [ft].
#: 300 ft upstream (as the replica simulates) and >= 200 m downstream (5 s at 35 m/s + margin).
EXTEND_BEFORE_FT = 300.0
EXTEND_AFTER_M = 270.0
#: I-80: where the CAD right road edge reaches lane 6's edge, ending the lane-7 merge taper [ft Local_Y].
I80_TAPER_END_FT = 1140.0


def local_to_map(local_x, local_y) -> np.ndarray:
    """NGSIM local (feet, X right of the left edge, Y along travel) -> map frame (metres, REP-103)."""
    return np.stack([FT * np.asarray(local_y, float), -FT * np.asarray(local_x, float)], axis=-1)


@dataclass
class LaneSpec:
    """One lane of one lane section: OpenDRIVE id (< 0, right of the reference line), type, NGSIM Lane_ID."""

    odr_id: int
    type: str
    number: int
    width: float = LANE_W
    # width polynomial records (sOffset, a, b, c, d); empty = constant `width`
    width_poly: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    successor: int | None = None  # odr id in the next section / next road (plain links only)
    predecessor: int | None = None
    mark: str = 'broken'  # outer road mark


@dataclass
class SectionSpec:
    s: float
    lanes: list[LaneSpec]


@dataclass
class RoadSpec:
    """A straight road: its reference line is the left edge of its left-most lane, heading `hdg`."""

    id: str
    name: str
    x: float
    y: float
    hdg: float
    length: float
    sections: list[SectionSpec]
    predecessor: tuple[str, str, str] | None = None  # (elementType, elementId, contactPoint or '')
    successor: tuple[str, str, str] | None = None


@dataclass
class DirectConnection:
    incoming: str
    linked: str
    lane_links: list[tuple[int, int]]  # (from odr id on incoming, to odr id on linked)
    contact: str = 'start'


@dataclass
class JunctionSpec:
    id: str
    name: str
    connections: list[DirectConnection]


@dataclass
class SiteSpec:
    name: str
    roads: list[RoadSpec]
    junctions: list[JunctionSpec]
    study_end_ft: float
    notes: list[str] = field(default_factory=list)


def _main_road(rid: str, name: str, y0_ft: float, y1_ft: float, lanes: list[LaneSpec],
               sections: list[SectionSpec] | None = None) -> RoadSpec:
    """A main-road stretch from Local_Y y0 to y1, reference line on the left edge (Local_X 0)."""
    start = local_to_map(0.0, y0_ft)
    return RoadSpec(rid, name, float(start[0]), float(start[1]), 0.0, FT * (y1_ft - y0_ft),
                    sections or [SectionSpec(0.0, lanes)])


def _ramp_road(rid: str, name: str, a_ft: tuple[float, float], b_ft: tuple[float, float], lane: LaneSpec) -> RoadSpec:
    """A one-lane straight ramp whose lane *centre* runs from local point a to b (feet)."""
    a, b = local_to_map(*a_ft), local_to_map(*b_ft)
    hdg = math.atan2(b[1] - a[1], b[0] - a[0])
    left = np.array([-math.sin(hdg), math.cos(hdg)])
    ref = a + 0.5 * lane.width * left
    return RoadSpec(rid, name, float(ref[0]), float(ref[1]), hdg, float(np.hypot(*(b - a))),
                    [SectionSpec(0.0, [lane])])


def _lanes(numbers: range, types: dict[int, str] | None = None, link: bool = True) -> list[LaneSpec]:
    types = types or {}
    return [LaneSpec(-k, types.get(k, 'driving'), k, successor=-k if link else None,
                     predecessor=-k if link else None) for k in numbers]


def us101_spec() -> SiteSpec:
    """US-101 southbound: 5 main lanes, Ventura on-ramp 7 -> auxiliary lane 6 -> Cahuenga off-ramp 8."""
    tan = math.tan(RAMP_ANGLE)
    end_ft = 2100.0 + EXTEND_AFTER_M / FT
    merge_ft, diverge_ft = 525.0, 1330.0
    mid_ft = 0.5 * (merge_ft + diverge_ft)
    m0 = _main_road('1', 'm0 US-101 upstream of the Ventura on-ramp', -EXTEND_BEFORE_FT, merge_ft, _lanes(range(1, 6)))
    m0.successor = ('junction', '100', '')
    # The auxiliary lane (Lane_ID 6) is one NGSIM lane but two OpenDRIVE lane sections: an
    # acceleration ("entry") lane fed by the on-ramp, then a deceleration ("exit") lane that
    # continues only as the off-ramp. OpenDRIVE has no weaving-lane type; the split is at mid-weave.
    sec_a = _lanes(range(1, 6)) + [LaneSpec(-6, 'entry', 6, successor=-6)]
    sec_b = _lanes(range(1, 6)) + [LaneSpec(-6, 'exit', 6, predecessor=-6)]
    for lane in sec_a[:5]:
        lane.predecessor = None
    for lane in sec_b[:5]:
        lane.successor = None
    m1 = _main_road('2', 'm1 US-101 weaving section (auxiliary lane 6)', merge_ft, diverge_ft, [],
                    [SectionSpec(0.0, sec_a), SectionSpec(FT * (mid_ft - merge_ft), sec_b)])
    m1.predecessor = ('junction', '100', '')
    m1.successor = ('junction', '200', '')
    m2 = _main_road('3', 'm2 US-101 downstream of the Cahuenga off-ramp', diverge_ft, end_ft, _lanes(range(1, 6)))
    m2.predecessor = ('junction', '200', '')
    for lane in m0.sections[0].lanes + m2.sections[0].lanes:
        lane.successor = lane.predecessor = None
    ramp_x0 = 66.0 + (merge_ft + EXTEND_BEFORE_FT) * tan
    r_on = _ramp_road('10', 'r_on Ventura Blvd on-ramp', (ramp_x0, -EXTEND_BEFORE_FT), (66.0, merge_ft),
                      LaneSpec(-1, 'onRamp', 7, mark='solid'))
    r_on.successor = ('junction', '100', '')
    r_off = _ramp_road('11', 'r_off Cahuenga Blvd off-ramp', (66.0, diverge_ft),
                       (66.0 + (end_ft - diverge_ft) * tan, end_ft), LaneSpec(-1, 'offRamp', 8, mark='solid'))
    r_off.predecessor = ('junction', '200', '')
    j1 = JunctionSpec('100', 'Ventura merge', [
        DirectConnection('1', '2', [(-k, -k) for k in range(1, 6)]),
        DirectConnection('10', '2', [(-1, -6)]),
    ])
    j2 = JunctionSpec('200', 'Cahuenga diverge', [
        DirectConnection('2', '3', [(-k, -k) for k in range(1, 6)]),
        DirectConnection('2', '11', [(-6, -1)]),
    ])
    return SiteSpec('us101', [m0, m1, m2, r_on, r_off], [j1, j2], 2100.0)


def i80_spec() -> SiteSpec:
    """I-80 eastbound: 6 main lanes (1 = HOV) and the Powell St on-ramp acceleration lane 7 up to 700 ft."""
    tan = math.tan(RAMP_ANGLE)
    end_ft = 1650.0 + EXTEND_AFTER_M / FT
    ramp_end_ft = 700.0
    types = {1: 'HOV'}
    m0 = _main_road('1', 'm0 I-80 upstream of the study area', -EXTEND_BEFORE_FT, 0.0, _lanes(range(1, 7), types))
    for lane in m0.sections[0].lanes:
        lane.predecessor = lane.successor = None
    m0.successor = ('junction', '100', '')
    m1_lanes = _lanes(range(1, 7), types) + [LaneSpec(-7, 'entry', 7, mark='solid', successor=-7)]
    for lane in m1_lanes:
        lane.predecessor = None
    m1 = _main_road('2', 'm1 I-80 with the Powell St acceleration lane 7', 0.0, ramp_end_ft, m1_lanes)
    m1.predecessor = ('junction', '100', '')
    m1.successor = ('road', '3', 'start')
    # Past the end of NGSIM's lane 7 the real road edge (CAD BOUNDARY11) still converges towards lane 6
    # until about Local_Y 1140 ft: a merge taper, width 12 ft (1 - u)^3 (u = 0..1 over the taper), within
    # about 3 ft of the CAD edge. It keeps late mergers on the map; it has no successor. NGSIM counts
    # vehicles there as Lane_ID 6 (real I-80 scene: Lane_ID 6 rows at Local_X 74-81 ft, Local_Y 704-837),
    # so the taper models Lane_ID 6.
    taper_m = FT * (I80_TAPER_END_FT - ramp_end_ft)
    w = LANE_W
    taper = LaneSpec(-7, 'entry', 6, mark='solid', predecessor=-7,
                     width_poly=[(0.0, w, -3 * w / taper_m, 3 * w / taper_m ** 2, -w / taper_m ** 3)])
    sec0 = _lanes(range(1, 7), types) + [taper]
    sec1 = _lanes(range(1, 7), types)
    for lane in sec1:
        lane.successor = None
    m2 = _main_road('3', 'm2 I-80 downstream of the merge (lane 7 taper, then 6 lanes)', ramp_end_ft, end_ft, [],
                    [SectionSpec(0.0, sec0), SectionSpec(taper_m, sec1)])
    m2.predecessor = ('road', '2', 'end')
    r_on = _ramp_road('10', 'r_on Powell St on-ramp', (78.0 + EXTEND_BEFORE_FT * tan, -EXTEND_BEFORE_FT), (78.0, 0.0),
                      LaneSpec(-1, 'onRamp', 7, mark='solid'))
    r_on.successor = ('junction', '100', '')
    j1 = JunctionSpec('100', 'Powell St merge', [
        DirectConnection('1', '2', [(-k, -k) for k in range(1, 7)]),
        DirectConnection('10', '2', [(-1, -7)]),
    ])
    return SiteSpec('i80', [m0, m1, m2, r_on], [j1], 1650.0)


SITE_SPECS = {'us101': us101_spec, 'i80': i80_spec}


def _fmt(v: float) -> str:
    return f'{v:.6f}'.rstrip('0').rstrip('.') if v != 0 else '0'


def to_xodr(spec: SiteSpec) -> bytes:
    """Serialise a site to OpenDRIVE 1.7 XML (deterministic: no date, fixed attribute order)."""
    root = ET.Element('OpenDRIVE')
    xs = [r.x for r in spec.roads] + [r.x + r.length * math.cos(r.hdg) for r in spec.roads]
    ys = [r.y for r in spec.roads] + [r.y + r.length * math.sin(r.hdg) for r in spec.roads]
    header = ET.SubElement(root, 'header', revMajor='1', revMinor='7', name=f'flash_ros {spec.name}',
                           version='1', north=_fmt(max(ys)), south=_fmt(min(ys) - 30), east=_fmt(max(xs)),
                           west=_fmt(min(xs)), vendor='flash_ros')
    ET.SubElement(header, 'userData', code='frame',
                  value='map: x = 0.3048 Local_Y, y = -0.3048 Local_X (NGSIM local feet), metres, REP-103')
    for road in spec.roads:
        junction = '-1'
        r = ET.SubElement(root, 'road', name=road.name, length=_fmt(road.length), id=road.id,
                          junction=junction, rule='RHT')
        link = ET.SubElement(r, 'link')
        for tag, val in (('predecessor', road.predecessor), ('successor', road.successor)):
            if val is not None:
                attrs = {'elementType': val[0], 'elementId': val[1]}
                if val[2]:
                    attrs['contactPoint'] = val[2]
                ET.SubElement(link, tag, **attrs)
        t = ET.SubElement(r, 'type', s='0', type='motorway')
        ET.SubElement(t, 'speed', max='65', unit='mph')
        pv = ET.SubElement(r, 'planView')
        g = ET.SubElement(pv, 'geometry', s='0', x=_fmt(road.x), y=_fmt(road.y), hdg=_fmt(road.hdg),
                          length=_fmt(road.length))
        ET.SubElement(g, 'line')
        ep = ET.SubElement(r, 'elevationProfile')
        ET.SubElement(ep, 'elevation', s='0', a='0', b='0', c='0', d='0')
        ET.SubElement(r, 'lateralProfile')
        lanes = ET.SubElement(r, 'lanes')
        for sec in road.sections:
            ls = ET.SubElement(lanes, 'laneSection', s=_fmt(sec.s))
            centre = ET.SubElement(ls, 'center')
            c = ET.SubElement(centre, 'lane', id='0', type='none', level='false')
            ET.SubElement(c, 'roadMark', sOffset='0', type='solid', weight='standard', color='yellow', width='0.15')
            right = ET.SubElement(ls, 'right')
            ordered = sorted(sec.lanes, key=lambda ln: -ln.odr_id)
            for i, lane in enumerate(ordered):
                el = ET.SubElement(right, 'lane', id=str(lane.odr_id), type=lane.type, level='false')
                if lane.successor is not None or lane.predecessor is not None:
                    lk = ET.SubElement(el, 'link')
                    if lane.predecessor is not None:
                        ET.SubElement(lk, 'predecessor', id=str(lane.predecessor))
                    if lane.successor is not None:
                        ET.SubElement(lk, 'successor', id=str(lane.successor))
                polys = lane.width_poly or [(0.0, lane.width, 0.0, 0.0, 0.0)]
                for so, a, b, cc, d in polys:
                    ET.SubElement(el, 'width', sOffset=_fmt(so), a=_fmt(a), b=repr(b), c=repr(cc), d=repr(d))
                mark = 'solid' if i == len(ordered) - 1 else lane.mark
                ET.SubElement(el, 'roadMark', sOffset='0', type=mark, weight='standard', color='standard',
                              width='0.15')
                ET.SubElement(el, 'userData', code='ngsim_lane_id', value=str(lane.number))
    for j in spec.junctions:
        je = ET.SubElement(root, 'junction', id=j.id, name=j.name, type='direct')
        for k, conn in enumerate(j.connections):
            ce = ET.SubElement(je, 'connection', id=str(k), incomingRoad=conn.incoming, linkedRoad=conn.linked,
                               contactPoint=conn.contact)
            for a, b in conn.lane_links:
                ET.SubElement(ce, 'laneLink', **{'from': str(a), 'to': str(b)})
    ET.indent(root, space='  ')
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding='utf-8') + b'\n'


def build_site(site: str, out_dir: str | Path) -> Path:
    """Write `<out_dir>/<site>.xodr` and return its path."""
    if site not in SITE_SPECS:
        raise ValueError(f"unknown site {site!r}: expected one of {sorted(SITE_SPECS)}")
    out = Path(out_dir) / f'{site}.xodr'
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix('.xodr.tmp')
    tmp.write_bytes(to_xodr(SITE_SPECS[site]()))
    tmp.replace(out)
    return out
