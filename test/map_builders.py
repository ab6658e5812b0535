"""Small OpenDRIVE test maps built with scenariogeneration (test support, not product code).

Every builder writes one .xodr into a folder and returns its path. Lanes are 3.5 m wide. Each map is
made to exercise one feature of flash_ros.map: a curve, a two-way road, left-hand traffic, a fork
through a junction, a lane-section split with an auxiliary lane, a lane drop, a rotated road far
from the origin (UTM-like coordinates).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scenariogeneration import xodr

WIDTH = 3.5


def _write(odr: xodr.OpenDrive, folder: Path, name: str) -> Path:
    odr.adjust_roads_and_lanes()
    path = Path(folder) / f'{name}.xodr'
    odr.write_xml(str(path))
    return path


def curve(folder: Path, radius: float = 300.0, angle_deg: float = 60.0, lanes: int = 3) -> Path:
    """100 m straight, an arc of `radius` turning left by `angle_deg`, 100 m straight; `lanes` lanes one way."""
    geo = [xodr.Line(100.0), xodr.Arc(1.0 / radius, angle=np.radians(angle_deg)), xodr.Line(100.0)]
    odr = xodr.OpenDrive(f'curve_{radius:.0f}')
    odr.add_road(xodr.create_road(geo, 1, left_lanes=0, right_lanes=lanes, lane_width=WIDTH))
    return _write(odr, folder, f'curve_{radius:.0f}')


def two_way(folder: Path, lanes: int = 2, rule: str = 'RHT', name: str = 'two_way') -> Path:
    """A 2 x `lanes` road: 150 m straight then a 400-m-radius arc of 30 deg, traffic both ways."""
    geo = [xodr.Line(150.0), xodr.Arc(1.0 / 400.0, angle=np.radians(30.0))]
    road = xodr.create_road(geo, 1, left_lanes=lanes, right_lanes=lanes, lane_width=WIDTH)
    road.rule = xodr.TrafficRule.LHT if rule == 'LHT' else xodr.TrafficRule.RHT
    odr = xodr.OpenDrive(name)
    odr.add_road(road)
    return _write(odr, folder, name)


def lht(folder: Path) -> Path:
    return two_way(folder, rule='LHT', name='lht')


def rotated(folder: Path, x0: float = 0.0, y0: float = 0.0, heading: float = 0.7, name: str = 'rotated') -> Path:
    """A 3-lane one-way road (200 m straight, 500 m arc of 20 deg) starting at (x0, y0) with `heading`."""
    geo = [xodr.Line(200.0), xodr.Arc(-1.0 / 500.0, angle=np.radians(20.0))]
    road = xodr.create_road(geo, 1, left_lanes=0, right_lanes=3, lane_width=WIDTH)
    road.planview.set_start_point(x0, y0, heading)
    odr = xodr.OpenDrive(name)
    odr.add_road(road)
    return _write(odr, folder, name)


def fork(folder: Path) -> Path:
    """A 3-lane road (1, 200 m) into junction 100: connecting road 101 continues all 3 lanes straight to road 2;
    connecting road 102 takes the right lane onto a ramp curving right (radius 150 m) to road 3 (1 lane).
    Every lane is typed 'driving': EXIT must come from the topology."""
    r1 = xodr.create_road(xodr.Line(200.0), 1, left_lanes=0, right_lanes=3, lane_width=WIDTH)
    c_main = xodr.create_road(xodr.Line(40.0), 101, left_lanes=0, right_lanes=3, lane_width=WIDTH, road_type=100)
    c_ramp = xodr.create_road(xodr.Arc(-1.0 / 150.0, angle=np.radians(15.0)), 102, left_lanes=0, right_lanes=1,
                              lane_width=WIDTH, road_type=100)
    r2 = xodr.create_road(xodr.Line(200.0), 2, left_lanes=0, right_lanes=3, lane_width=WIDTH)
    r3 = xodr.create_road([xodr.Arc(-1.0 / 150.0, angle=np.radians(15.0)), xodr.Line(150.0)], 3, left_lanes=0,
                          right_lanes=1, lane_width=WIDTH)
    r1.add_successor(xodr.ElementType.junction, 100)
    c_main.add_predecessor(xodr.ElementType.road, 1, xodr.ContactPoint.end)
    c_main.add_successor(xodr.ElementType.road, 2, xodr.ContactPoint.start)
    c_ramp.add_predecessor(xodr.ElementType.road, 1, xodr.ContactPoint.end, lane_offset=-2)
    c_ramp.add_successor(xodr.ElementType.road, 3, xodr.ContactPoint.start)
    r2.add_predecessor(xodr.ElementType.junction, 100)
    r3.add_predecessor(xodr.ElementType.junction, 100)
    junction = xodr.create_junction([c_main, c_ramp], 100, [r1, r2, r3])
    odr = xodr.OpenDrive('fork')
    for r in (r1, c_main, c_ramp, r2, r3):
        odr.add_road(r)
    odr.add_junction(junction)
    return _write(odr, folder, 'fork')


def split(folder: Path) -> Path:
    """2 lanes for 100 m, then over 100..150 m an auxiliary lane opens on the right (3 lanes to 400 m): the
    lane sections of the split carry the new lane (id -3) from zero width."""
    road = xodr.create_road(xodr.Line(400.0), 1, left_lanes=0, right_lanes=[xodr.LaneDef(100.0, 150.0, 2, 3, -3)],
                            lane_width=WIDTH)
    odr = xodr.OpenDrive('split')
    odr.add_road(road)
    return _write(odr, folder, 'split')


def drop(folder: Path) -> Path:
    """3 lanes for 200 m, then the right lane (id -3) tapers to nothing over 200..260 m: 2 lanes to 450 m."""
    road = xodr.create_road(xodr.Line(450.0), 1, left_lanes=0, right_lanes=[xodr.LaneDef(200.0, 260.0, 3, 2, -3)],
                            lane_width=WIDTH)
    odr = xodr.OpenDrive('drop')
    odr.add_road(road)
    return _write(odr, folder, 'drop')


def reversed_junction(folder: Path) -> Path:
    """Two 2 + 2 two-way roads (1: x 0..200, 2: x 240..440) joined through junction 100 by connecting road 101
    whose reference line runs *backwards*, from road 2's start to road 1's end: eastbound traffic drives it
    against its reference line (its left lanes), westbound along it."""
    r1 = xodr.create_road(xodr.Line(200.0), 1, left_lanes=2, right_lanes=2, lane_width=WIDTH)
    c = xodr.create_road(xodr.Line(40.0), 101, left_lanes=2, right_lanes=2, lane_width=WIDTH, road_type=100)
    r2 = xodr.create_road(xodr.Line(200.0), 2, left_lanes=2, right_lanes=2, lane_width=WIDTH)
    r1.planview.set_start_point(0.0, 0.0, 0.0)
    c.planview.set_start_point(240.0, 0.0, np.pi)
    r2.planview.set_start_point(240.0, 0.0, 0.0)
    r1.add_successor(xodr.ElementType.junction, 100)
    r2.add_predecessor(xodr.ElementType.junction, 100)
    c.add_predecessor(xodr.ElementType.road, 2, xodr.ContactPoint.start)
    c.add_successor(xodr.ElementType.road, 1, xodr.ContactPoint.end)
    junction = xodr.create_junction([c], 100, [r1, r2])
    odr = xodr.OpenDrive('reversed_junction')
    for r in (r1, c, r2):
        odr.add_road(r)
    odr.add_junction(junction)
    return _write(odr, folder, 'reversed_junction')


def drop_linked(folder: Path) -> Path:
    """`drop`, with the tapering lane linked to the neighbour it merges into (section 1 lane -3 -> section 2
    lane -2), as some exporters write a lane drop: the link joins centre lines 1.75 m apart."""
    path = drop(folder)
    text = path.read_text()
    sec = text.split('<laneSection')
    # section 1 (index 2 of the split): lane -3 gets a successor link to -2
    head, rest = sec[2].split('<lane id="-3"', 1)
    lane, tail = rest.split('</lane>', 1)
    lane = lane.replace('<link/>', '<link><successor id="-2"/></link>', 1)
    if '<successor id="-2"/>' not in lane:
        lane = lane.replace('<link>', '<link><successor id="-2"/>', 1)
    sec[2] = head + '<lane id="-3"' + lane + '</lane>' + tail
    out = Path(folder) / 'drop_linked.xodr'
    out.write_text('<laneSection'.join(sec))
    return out


def merge(folder: Path) -> Path:
    """A 1-lane ramp (road 3) joins a 3-lane road through junction 100: connecting road 102 (an arc) leads
    the ramp into the right lane of road 2, connecting road 101 carries road 1's three lanes. All lanes typed
    'driving': ENTER must come from the topology."""
    r1 = xodr.create_road(xodr.Line(200.0), 1, left_lanes=0, right_lanes=3, lane_width=WIDTH)
    c_main = xodr.create_road(xodr.Line(40.0), 101, left_lanes=0, right_lanes=3, lane_width=WIDTH, road_type=100)
    c_ramp = xodr.create_road(xodr.Arc(-1.0 / 150.0, angle=np.radians(15.0)), 102, left_lanes=0, right_lanes=1,
                              lane_width=WIDTH, road_type=100)
    r2 = xodr.create_road(xodr.Line(300.0), 2, left_lanes=0, right_lanes=3, lane_width=WIDTH)
    r3 = xodr.create_road(xodr.Line(150.0), 3, left_lanes=0, right_lanes=1, lane_width=WIDTH)
    r1.add_successor(xodr.ElementType.junction, 100)
    r3.add_successor(xodr.ElementType.junction, 100)
    c_main.add_predecessor(xodr.ElementType.road, 1, xodr.ContactPoint.end)
    c_main.add_successor(xodr.ElementType.road, 2, xodr.ContactPoint.start)
    c_ramp.add_predecessor(xodr.ElementType.road, 3, xodr.ContactPoint.end)
    c_ramp.add_successor(xodr.ElementType.road, 2, xodr.ContactPoint.start, lane_offset=-2)
    r2.add_predecessor(xodr.ElementType.junction, 100)
    junction = xodr.create_junction([c_main, c_ramp], 100, [r1, r2, r3])
    odr = xodr.OpenDrive('merge')
    for r in (r1, c_main, r2, c_ramp, r3):
        odr.add_road(r)
    odr.add_junction(junction)
    return _write(odr, folder, 'merge')
