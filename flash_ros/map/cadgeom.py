"""What the real NGSIM CAD line work (``../shared/ngsim/geometry``) says in the NGSIM local frame.

The CAD centre lines are in State Plane feet and follow the real, curved road.
Projecting every line onto the lane-1 centre line (arc length s, signed lateral
offset d, + left) straightens the road the way NGSIM's local frame does, so lane
spacings and ramp positions can be compared with the schematic layout of
``SITES.md``. Local_Y = s - origin, with the origins the replica's README
derives (US-101: s 75 ft is Local_Y 0; I-80: s 2172.7 ft is Local_Y 0).
`build_maps --geometry` prints this report; docs/map.md quotes it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Arc length along the CAD lane-1 centre line at Local_Y = 0 [ft] (replica README, "How the origins were chosen").
LOCAL_Y_ORIGIN = {'us101': 75.0, 'i80': 2172.7}
FILES = {'us101': ('centerlines101.txt', 'boundaries101.txt'), 'i80': ('centerlines80.txt', 'boundaries80.txt')}
STUDY_FT = {'us101': 2100.0, 'i80': 1650.0}


def read_polylines(path: Path) -> dict[str, np.ndarray]:
    """CENTERLINES / BOUNDARIES text of NGSIM.jl: name -> (n, 2) State Plane feet."""
    tok = Path(path).read_text().split()
    if not tok or tok[0] not in ('CENTERLINES', 'BOUNDARIES'):
        raise ValueError(f'{path}: expected a CENTERLINES or BOUNDARIES header, got {tok[:1]}')
    count, i, out = int(tok[1]), 2, {}
    for _ in range(count):
        if tok[i] == 'CENTERLINE':
            name, n, i = tok[i + 1], int(tok[i + 2]), i + 3
        else:  # BOUNDARY k
            name, n, i = f'{tok[i]}{tok[i + 1]}', int(tok[i + 2]), i + 3
        out[name] = np.array(tok[i:i + 2 * n], dtype=np.float64).reshape(n, 2)
        i += 2 * n
    return out


def project(poly: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s, d) of points on a polyline: nearest segment, d positive to the left (vectorised over points x segments)."""
    seg = np.diff(poly, axis=0)
    ln = np.hypot(seg[:, 0], seg[:, 1])
    u = seg / ln[:, None]
    cum = np.r_[0.0, np.cumsum(ln)]
    rx = pts[:, None, 0] - poly[None, :-1, 0]
    ry = pts[:, None, 1] - poly[None, :-1, 1]
    along = np.clip(rx * u[:, 0] + ry * u[:, 1], 0.0, ln)
    ex = rx - along * u[:, 0]
    ey = ry - along * u[:, 1]
    k = np.argmin(ex * ex + ey * ey, axis=1)
    r = np.arange(len(pts))
    d = u[k, 0] * ry[r, k] - u[k, 1] * rx[r, k]
    return cum[k] + along[r, k], d


def lane_offsets(site: str, geometry: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every CAD centre line as (Local_Y [ft], offset right of the lane-1 centre [ft]) samples."""
    lines = read_polylines(Path(geometry) / FILES[site][0])
    ref = lines['centerline1']
    out = {}
    for name, pts in lines.items():
        s, d = project(ref, pts)
        out[name] = (s - LOCAL_Y_ORIGIN[site], -d)
    return out


def report(site: str, geometry: Path) -> str:
    """Text table: per CAD centre line, its Local_Y extent, and its offset right of lane 1 inside the study area."""
    rows = [f'CAD geometry of {site} ({geometry}), projected on the lane-1 centre line '
            f'(Local_Y = s - {LOCAL_Y_ORIGIN[site]} ft):',
            f'  {"line":<12} {"Local_Y from..to ft":>20} {"length ft":>9}  offset right of lane 1 in the study area ft']
    lines = read_polylines(Path(geometry) / FILES[site][0])
    for name, (y, off) in lane_offsets(site, geometry).items():
        length = float(np.hypot(*np.diff(lines[name], axis=0).T).sum())
        inside = (y >= 0) & (y <= STUDY_FT[site])
        if inside.any():
            o = off[inside]
            med = np.median(o)
            par = y[np.abs(off - med) < 2.0]
            stat = (f'median {med:6.1f}  min {o.min():6.1f}  max {o.max():6.1f}  '
                    f'within 2 ft of median: Local_Y {par.min():5.0f}..{par.max():5.0f}')
        else:
            stat = 'outside the study area'
        rows.append(f'  {name:<12} {y.min():9.0f}..{y.max():<9.0f} {length:9.0f} {stat}')
    return '\n'.join(rows)
