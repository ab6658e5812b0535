"""Global_X/Global_Y (California State Plane NAD83 zone III, feet) <-> the project's map frame (metres).

NGSIM rows carry both the local schematic position (Local_X/Local_Y, from which
the map frame is defined) and a State Plane position. The two are related by a
rigid transform per site (a rotation and a translation, scale 1 in feet), but the
real files never published it: `fit_global_transform` fits it per file from rows
that have both (least squares, Kabsch in 2-D); `REPLICA` holds the fixed
transforms the simulated replica was written with (``replica/README.md``).

In map terms: ``global_ft = t + R(theta) @ (map_xy / 0.3048)``, where theta is
the heading of the +Local_Y axis (map +x) from State Plane +X, counter-clockwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FT = 0.3048


@dataclass(frozen=True)
class GlobalTransform:
    """Rigid map <-> State Plane transform; `rms_ft` is the fit residual (0 for a given transform)."""

    theta: float  # rad, heading of map +x in State Plane
    tx: float  # State Plane ft of the map origin (Local_X = Local_Y = 0)
    ty: float
    rms_ft: float = 0.0
    n_rows: int = 0

    def to_map(self, global_x, global_y) -> tuple[np.ndarray, np.ndarray]:
        """State Plane feet -> map metres."""
        dx = np.asarray(global_x, np.float64) - self.tx
        dy = np.asarray(global_y, np.float64) - self.ty
        c, s = np.cos(self.theta), np.sin(self.theta)
        return FT * (c * dx + s * dy), FT * (-s * dx + c * dy)

    def to_global(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Map metres -> State Plane feet."""
        x = np.asarray(x, np.float64) / FT
        y = np.asarray(y, np.float64) / FT
        c, s = np.cos(self.theta), np.sin(self.theta)
        return self.tx + c * x - s * y, self.ty + s * x + c * y


#: The replica's frozen transforms (../shared/ngsim/replica/README.md, "Global_X / Global_Y").
REPLICA = {
    'us101': GlobalTransform(-0.7248249633, 6451120.989, 1873352.159),
    'i80': GlobalTransform(1.7115728664, 6042832.909, 2133114.765),
}


class GeorefError(ValueError):
    """Too few or degenerate rows to fit a transform."""


def fit_global_transform(map_x, map_y, global_x, global_y, *, source: str = '<rows>') -> GlobalTransform:
    """Least-squares rigid transform from rows that have both a map position and Global_X/Y (feet).

    Rows with a non-finite value or a zero Global position (missing in some
    exports) are ignored. Needs at least 2 distinct points spread over > 10 m.
    """
    mx, my, gx, gy = (np.asarray(v, np.float64).ravel() for v in (map_x, map_y, global_x, global_y))
    ok = np.isfinite(mx) & np.isfinite(my) & np.isfinite(gx) & np.isfinite(gy) & ((gx != 0) | (gy != 0))
    if ok.sum() < 2:
        raise GeorefError(f'{source}: {int(ok.sum())} rows with both map and Global positions; need >= 2')
    p = np.stack([mx[ok], my[ok]], axis=1) / FT
    q = np.stack([gx[ok], gy[ok]], axis=1)
    if np.ptp(p, axis=0).max() < 10.0 / FT:
        raise GeorefError(f'{source}: the rows span less than 10 m; the heading is undetermined')
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    h = (p - pc).T @ (q - qc)
    theta = float(np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]))
    c, s = np.cos(theta), np.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    t = qc - rot @ pc
    resid = q - (p @ rot.T + t)
    rms = float(np.sqrt(np.mean(np.sum(resid * resid, axis=1))))
    return GlobalTransform(theta, float(t[0]), float(t[1]), rms, int(ok.sum()))
