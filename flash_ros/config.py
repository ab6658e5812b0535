"""Typed configuration of the whole predictor; the defaults are the paper's values.

One file, `config/predictor.yaml`, serves both the ROS node (as a ROS 2 params file)
and the ROS-free tools: `load_config` reads the `ros__parameters` block and maps the
dotted names (`trajectory.lookahead`) onto these dataclasses. Every field carries
its valid range so the node can declare descriptors and reject bad values at
start-up with the field's name.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


def _f(default, lo=None, hi=None, doc=''):
    return field(default=default, metadata={'min': lo, 'max': hi, 'doc': doc})


@dataclass
class TrajectoryConfig:
    """Pure pursuit on a kinematic bicycle (paper, "Pure Pursuit Trajectory Generator")."""

    lookahead: float = _f(10.0, 1.0, 50.0, 'pure-pursuit lookahead l_d [m] (the minimum)')
    paper_exact: bool = _f(False, doc="the paper's pure pursuit exactly: l_d = lookahead fixed (lookahead_time "
                           "ignored), no lateral-acceleration, lateral-jerk or steering caps (docs/core.md)")
    lookahead_time: float = _f(2.0, 0.0, 10.0, 'l_d = max(lookahead, lookahead_time * speed) [s]; 0 = fixed l_d')
    k_speed: float = _f(2.0, 0.1, 20.0, 'proportional gain of the speed loop')
    k_steer: float = _f(2.0, 0.1, 20.0, 'proportional gain of the steering loop')
    tau: int = _f(5, 0, 20, 'speed target taken tau steps ahead')
    dt: float = _f(0.1, 0.01, 1.0, 'integration step [s]')
    horizon: float = _f(5.0, 1.0, 10.0, 'prediction horizon [s]')
    max_accel: float = _f(6.0, 0.5, 20.0, '|a| limit [m/s^2]')
    max_jerk: float = _f(10.0, 0.5, 100.0, '|jerk| limit [m/s^3]')
    max_steer: float = _f(0.6, 0.05, 1.2, '|steering angle| limit [rad]')
    wheelbase_ratio: float = _f(0.6, 0.3, 0.9, 'wheelbase L = ratio * vehicle length')
    rear_ratio: float = _f(0.5, 0.0, 1.0, 'rear axle to centre of mass L_r = ratio * L')
    lateral_sigma0: float = _f(0.1, 0.0, 10.0, 'lateral sd at t=0 [m] (validation split, docs/core.md)')
    lateral_sigma_rate: float = _f(0.26, 0.0, 10.0, 'growth of lateral sd per second [m/s]')
    calibrated: bool = _f(True, doc='scale the Flash position covariances by the per-horizon factors of '
                          '<model dir>/calibration.json (flash_ros.motion.calibration); no file = no scaling')


@dataclass
class InferenceConfig:
    """Recursive Bayesian goal inference (paper, "Bayesian Inference")."""

    sigma_x: float = _f(0.4, 0.01, 10.0, 'likelihood sd of x [m]')
    sigma_y: float = _f(0.4, 0.01, 10.0, 'likelihood sd of y [m]')
    sigma_phi: float = _f(0.15, 0.001, 3.2, 'likelihood sd of the velocity direction [rad]')
    lam: float = _f(0.5, 0.0, 100.0, 'lateral-acceleration bias lambda')
    max_alpha: float = _f(0.0, 0.0, 100.0, 'lateral acceleration free of bias [m/s^2]')
    gamma: float = _f(0.1, 0.001, 1.0, 'forgetting factor (mix with the uniform); > 0 so that a goal at '
                      'probability 0 can come back')


@dataclass
class GoalConfig:
    """Goal and target-path extraction from the lane graph."""

    depth: int = _f(3, 1, 10, 'lane-graph traversal depth')
    path_length: float = _f(220.0, 50.0, 1000.0, 'target path length ahead of the agent [m]')
    path_spacing: float = _f(1.0, 0.1, 5.0, 'target path point spacing [m]')
    offset_min: float = _f(0.2, 0.0, 5.0, '|lateral offset| below which no follow-offset goal is made [m]: a '
                           'centred vehicle gets FOLLOW_LANE only (docs/map.md, Goals)')


@dataclass
class FeatureConfig:
    """Motion-profile features (paper, "Motion Profile Prediction")."""

    radius: float = _f(60.0, 5.0, 300.0, 'neighbourhood radius [m]')
    max_front: int = _f(3, 0, 3, 'front agents considered')
    max_side: int = _f(3, 0, 3, 'side agents considered')
    min_front_gap: float = _f(-1.0, -100.0, 0.0, 'a vehicle ahead whose bumper-to-bumper gap is below this [m] '
                              'overlaps the agent: not a front agent (ghost or mis-sized tracks; not in training)')
    in_view: bool = _f(True, doc='the profiles see the other agents (front and side agents, the stream trend); false: '
                       'every agent is predicted as if alone (the isolated evaluation, evaluate --isolate)')


@dataclass
class GateConfig:
    """Plausibility gates at the predictor's door (flash_ros.gates, docs/node.md "Gates")."""

    max_speed: float = _f(90.0, 1.0, 200.0, 'reject a row with |(vx, vy)| above this [m/s] (324 km/h: no road '
                          'vehicle); also the speed a jump from the last sample may need before a fresh track')
    max_accel: float = _f(30.0, 1.0, 200.0, 'an agent whose history fit needs |a| above this [m/s^2] (3 g: no '
                          'road vehicle) starts a fresh track')
    max_length: float = _f(40.0, 1.0, 200.0, 'reject a row with length outside (0, max_length] [m] (longest '
                           'road trains are about 40 m)')
    max_width: float = _f(6.0, 0.5, 50.0, 'reject a row with width outside (0, max_width] [m] (oversize loads)')
    map_margin: float = _f(200.0, 0.0, 100000.0, 'reject a row farther than this outside the map extent [m] '
                           '(objects about to enter the map are kept: they get the CV fallback)')
    jump_margin: float = _f(5.0, 0.0, 1000.0, 'slack of the jump test [m]: a row farther from the agent\'s last '
                            'sample than max_speed * dt + jump_margin starts a fresh track (tracker noise, '
                            'a repeated stamp)')
    max_objects: int = _f(1000, 1, 1000000, 'rows kept per frame; beyond it the nearest to the map extent are '
                          'kept and the rest counted (bounds memory and time, docs/node.md)')


@dataclass
class PredictorConfig:
    """Everything `Predictor` needs; `site` picks a bundled map unless `map_path` is set."""

    site: str = _f('us101', doc='bundled map: us101 or i80')
    map_path: str = _f('', doc='map file by suffix: .xodr (OpenDRIVE) or .osm (Lanelet2); empty = the bundled map '
                       'of `site`')
    map_origin: str = _f('auto', doc="local-frame origin of map_path: 'auto' (the map's centre if it lies "
                         "over 10 km from its frame's origin, else 0,0) or 'x,y' in map coordinates [m]")
    map_projector: str = _f('Local', doc="Lanelet2 only, for nodes without local_x / local_y (Autoware "
                            "map_projector_info names): Local (local_x / local_y required), LocalCartesianUTM "
                            "(= UTM; lanelet2 UtmProjector) or LocalCartesian, at map_origin_lat / _lon; MGRS "
                            "and TransverseMercator are not in lanelet2 1.2.3 and refused")
    map_origin_lat: float = _f(0.0, -90.0, 90.0, 'Lanelet2 only: latitude of the projector origin [deg]')
    map_origin_lon: float = _f(0.0, -180.0, 180.0, 'Lanelet2 only: longitude of the projector origin [deg]')
    model_dir: str = _f('', doc='expert weights folder; empty = the bundled weights')
    method: str = _f('flash', doc='flash, cv (constant velocity) or da (decaying acceleration)')
    drop_after: float = _f(1.0, 0.0, 60.0, 'forget an agent unseen for this long [s]')
    max_gap: float = _f(2.0, 0.05, 60.0, 'a longer gap between frames resets all agent state [s]')
    output_dt: float = _f(0.1, 0.1, 1.0, 'time step of the published trajectories [s]')
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)
    goals: GoalConfig = field(default_factory=GoalConfig)
    features: FeatureConfig = field(default_factory=FeatureConfig)
    gates: GateConfig = field(default_factory=GateConfig)


#: Parameters of the ROS node only (transport), ignored by the ROS-free core.
NODE_PARAMS = ('use_sim_time', 'qos_depth', 'publish_markers', 'publish_objects', 'publish_table', 'publish_autoware',
               'publish_modes', 'publish_top_k', 'input_type', 'input_queue', 'max_input_age', 'map_frame')


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range."""


def flatten(cfg: PredictorConfig) -> dict[str, Any]:
    """Dotted-name view (`trajectory.lookahead`) used for ROS parameters."""
    out = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            for g in dataclasses.fields(value):
                out[f'{f.name}.{g.name}'] = getattr(value, g.name)
        else:
            out[f.name] = value
    return out


def field_specs() -> dict[str, dataclasses.Field]:
    """Dotted name -> dataclass field (type, default, range, doc) of every parameter."""
    out = {}
    for f in dataclasses.fields(PredictorConfig):
        if f.default_factory is not dataclasses.MISSING:
            for g in dataclasses.fields(f.default_factory):
                out[f'{f.name}.{g.name}'] = g
        else:
            out[f.name] = f
    return out


def from_flat(values: dict[str, Any], source: str = '<dict>') -> PredictorConfig:
    """Build and validate a config from dotted names; unknown names and bad values raise."""
    specs = field_specs()
    cfg = PredictorConfig()
    for name, value in values.items():
        if name not in specs:
            raise ConfigError(f'{source}: unknown parameter {name!r}')
        spec = specs[name]
        want = type(spec.default)
        if want is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, want) or isinstance(value, bool) != (want is bool):
            raise ConfigError(f'{source}: {name} must be {want.__name__}, got {value!r}')
        lo, hi = spec.metadata.get('min'), spec.metadata.get('max')
        if lo is not None and value < lo or hi is not None and value > hi:
            raise ConfigError(f'{source}: {name}={value!r} is outside [{lo}, {hi}]')
        target = cfg
        *parents, leaf = name.split('.')
        for p in parents:
            target = getattr(target, p)
        setattr(target, leaf, value)
    if cfg.site not in ('us101', 'i80') and not cfg.map_path:
        raise ConfigError(f"{source}: site must be 'us101' or 'i80' (or set map_path), got {cfg.site!r}")
    if cfg.method not in ('flash', 'cv', 'da'):
        raise ConfigError(f"{source}: method must be flash, cv or da, got {cfg.method!r}")
    try:
        check_projector(cfg.map_projector)
    except ValueError as exc:
        raise ConfigError(f'{source}: {exc}') from None
    return cfg



#: map_projector values this reader implements (Autoware map_projector_info names) -> lanelet2 projector.
#: 'Local': the nodes' local_x / local_y (required on every node); 'LocalCartesianUTM' (alias 'UTM'):
#: lanelet2's UtmProjector, UTM relative to the origin; 'LocalCartesian': lanelet2's
#: LocalCartesianProjector, east-north-up at the origin.
PROJECTORS = ('Local', 'LocalCartesianUTM', 'UTM', 'LocalCartesian')
#: Autoware projector names lanelet2 1.2.3 does not offer (Autoware's own lanelet2_extension does).
REFUSED = ('MGRS', 'TransverseMercator')


def check_projector(projector: str) -> None:
    """Raise ValueError unless `projector` is one of PROJECTORS (MGRS / TransverseMercator are refused by name)."""
    if projector in PROJECTORS:
        return
    if projector in REFUSED:
        raise ValueError(f'map_projector {projector!r} is not offered by lanelet2 1.2.3: use a map whose nodes carry '
                         f"local_x / local_y (map_projector 'Local'), or one of {', '.join(PROJECTORS[1:])} with "
                         'map_origin_lat / map_origin_lon')
    raise ValueError(f"map_projector must be one of {', '.join(PROJECTORS)}, got {projector!r}")

def _flatten_nested(d: dict, prefix: str = '') -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten_nested(v, key + '.'))
        else:
            out[key] = v
    return out


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> PredictorConfig:
    """Read a ROS 2 params file (`<node>: ros__parameters: ...`) or a plain nested YAML."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f'{path}: config file not found') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML: {exc}') from None
    for value in doc.values() if isinstance(doc, dict) else ():
        if isinstance(value, dict) and 'ros__parameters' in value:
            doc = value['ros__parameters']
            break
    flat = _flatten_nested(doc)
    for name in NODE_PARAMS:
        flat.pop(name, None)
    flat.update(overrides or {})
    return from_flat(flat, str(path))
