"""The `predictor` ROS 2 node: tracked objects in, weighted trajectories with covariances out, every frame.

Topics (relative to the node, default name `predictor`; docs/node.md):
  in   ~/input/objects              sensor_msgs/PointCloud2 object table (input_type: table, flash_ros.ros.codec),
                                    flash_msgs/TrackedObjects (flash) or autoware_perception_msgs/TrackedObjects
                                    (autoware)
  out  ~/output/objects             flash_msgs/PredictedAgents: per agent its state and every mode with covariances
  out  ~/output/predictions         sensor_msgs/PointCloud2 prediction table (publish_table), for bags and tools
  out  ~/output/predicted_objects   autoware_perception_msgs/PredictedObjects, when that package is importable
  out  ~/output/markers             visualization_msgs/MarkerArray (flash_ros.ros.markers), when subscribed
  out  /diagnostics                 diagnostic_msgs/DiagnosticArray at 1 Hz (flash_ros.ros.diagnostics)
  out  ~/debug/processing_time_ms   std_msgs/Float64  decode + predict + encode + publish of one frame
  out  ~/debug/input_age_ms         std_msgs/Float64  node clock minus input stamp (sim time check)
  out  ~/debug/counters             std_msgs/String   JSON counters, latched (transient local)

Design, and why:
- Raw CDR in and out (flash_ros.ros.codec, flash_ros.ros.typed, flash_ros.ros.autoware): one
  definition of each wire format, vectorised, and no per-row Python to build ROS messages.
- The input subscription is waited on by its own thread (`read_input`: an rcl wait set with that
  subscription and its QoS events alone, not the executor's Python per message), which only
  queues the bytes; the main thread decodes, predicts and publishes; the executor serves
  parameters and timers. `input_queue: latest` keeps only the newest waiting frame (a live
  stack wants the freshest answer; what is dropped is counted), `all` answers every frame in
  order (replay, evaluation). SIGINT / SIGTERM stop the node promptly at any moment.
- A frame that fails (undecodable, another frame id than `map_frame`, older than
  `max_input_age`, or an exception in the predictor) is logged (throttled), counted by reason
  and skipped; after a predictor exception its state is reset.
- Map and weights are loaded before any I/O exists: a missing or corrupt file ends the process
  with exit status 1 and a message naming the file. A plain node, not a lifecycle node: see
  docs/node.md for the reasoning.
- Output header stamps are copied byte-exact from the input message (float seconds cannot
  hold a nanosecond epoch stamp).
"""

from __future__ import annotations

import argparse
import difflib
import gc
import json
import os
import signal
import struct
import sys
import tempfile
import threading
import time
import traceback
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from flash_ros.config import NODE_PARAMS, ConfigError, PredictorConfig, field_specs, from_flat
from flash_ros.frame import PUBLISH_MODES, top_modes

NODE_NAME = 'predictor'
INPUT_TOPIC = '~/input/objects'
PREDICTIONS_TOPIC = '~/output/predictions'
OBJECTS_TOPIC = '~/output/objects'
AUTOWARE_TOPIC = '~/output/predicted_objects'
DIAGNOSTICS_TOPIC = '/diagnostics'
#: Seconds between two /diagnostics messages.
DIAGNOSTICS_PERIOD = 1.0
MARKERS_TOPIC = '~/output/markers'
PROCESSING_TOPIC = '~/debug/processing_time_ms'
AGE_TOPIC = '~/debug/input_age_ms'
COUNTERS_TOPIC = '~/debug/counters'

#: input_queue: all keeps at most this many frames waiting; beyond it the oldest is dropped and
#: counted (the node is then permanently slower than its input).
BACKLOG_LIMIT = 1000
#: input_queue latest: the input thread waits at most this long [s] after queueing a frame the main thread was idle
#: for, until it is answered (`Inbox.hold`); then it takes the next message.
HOLD_LIMIT = 0.1
#: ... and only if the main thread had been idle this long [s]: one that has just answered a frame is behind its
#: input, and the input thread must go on taking frames so that the newest is answered next.
HOLD_MIN_IDLE = 0.005
INPUT_TYPES = ('table', 'flash', 'autoware')
INPUT_QUEUES = ('latest', 'all')
#: Warn when the node clock and the input stamps disagree by more than this [s].
AGE_WARNING = 5.0
#: Minimum seconds between two log lines of the same kind of problem.
LOG_THROTTLE = 2.0
#: use_sim_time: the longest a frame waits [s] for the first /clock message (`PredictorNode._clock_ns`).
SIM_CLOCK_WAIT = 1.0
#: The input thread's longest wait [ns] before it looks at the stop flag again.
INPUT_WAIT_NS = 100_000_000

#: Node-only parameters: (default, description, integer range or None).
NODE_PARAM_SPECS: dict[str, tuple[Any, str, tuple[int, int] | None]] = {
    'qos_depth': (10, 'history depth of the reliable input and output queues', (1, 1000)),
    'publish_markers': (True, 'publish the MarkerArray on ~/output/markers (only built when subscribed)', None),
    'publish_objects': (True, 'publish flash_msgs/PredictedAgents on ~/output/objects', None),
    'publish_table': (True, 'publish the PointCloud2 prediction table on ~/output/predictions', None),
    'publish_autoware': (True, 'publish autoware_perception_msgs/PredictedObjects on ~/output/predicted_objects '
                               '(when the package is importable)', None),
    'publish_modes': ('all', 'modes of each agent in the outputs: all (one per goal), top_k (the publish_top_k most '
                             'probable) or most_likely (one); probabilities stay the posterior', None),
    'publish_top_k': (3, 'modes per agent with publish_modes top_k', (1, 64)),
    'input_type': ('table', 'table (sensor_msgs/PointCloud2 object table), flash (flash_msgs/TrackedObjects) or '
                            'autoware (autoware_perception_msgs/TrackedObjects) on ~/input/objects', None),
    'input_queue': ('latest', 'latest: answer the newest frame, drop (and count) older waiting ones (live); '
                              'all: answer every frame in order (replay, evaluation)', None),
    'max_input_age': (0.0, 'reject frames older than this by the node clock [s]; 0 = no limit', (0.0, 3600.0)),
    'map_frame': ('map', 'frame id the input must be in (the frame of the OpenDRIVE map)', None),
}
assert set(NODE_PARAM_SPECS) | {'use_sim_time'} == set(NODE_PARAMS), 'node parameters out of step with config.py'


#: Shared-memory segment of the node's Fast DDS participant [bytes]. Fast DDS' default (512 KiB)
#: is smaller than one prediction table (about 1.2 MB for 150 agents): the fragments that do not
#: fit are dropped and repaired by the reliable protocol's NACK round trip, about 11 ms per
#: message (measured: 13.4 ms median for a 1.2 MB message, 2.8 ms with this segment).
SHM_SEGMENT_SIZE = 16 * 1024 * 1024
#: The node's Fast DDS profile: Fast DDS' default transports (shared memory + UDPv4), with a
#: shared-memory segment that holds several prediction tables. See `fastdds_profile`.
FASTDDS_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>flash_ros_shm</transport_id>
      <type>SHM</type>
      <segment_size>{SHM_SEGMENT_SIZE}</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>flash_ros_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="flash_ros_predictor" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>flash_ros_shm</transport_id>
        <transport_id>flash_ros_udpv4</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
#: Any of these (variables set, files in the working directory) means the user configures Fast DDS:
#: the node then leaves it alone.
FASTDDS_USER_SETTINGS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
                         'FASTDDS_BUILTIN_TRANSPORTS')
FASTDDS_USER_FILES = ('DEFAULT_FASTRTPS_PROFILES.xml', 'DEFAULT_FASTDDS_PROFILES.xml')


#: glibc's mallopt parameters (malloc.h) and the values `keep_heap` sets: blocks up to HEAP_MMAP_THRESHOLD (glibc's
#: ceiling on 64-bit) come from the heap, and the heap is given back to the system only above HEAP_TRIM_THRESHOLD free.
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
HEAP_MMAP_THRESHOLD = 32 * 1024 * 1024
HEAP_TRIM_THRESHOLD = 256 * 1024 * 1024
#: Set by the user: `keep_heap` leaves glibc's malloc alone.
MALLOC_USER_SETTINGS = ('MALLOC_TRIM_THRESHOLD_', 'MALLOC_MMAP_THRESHOLD_', 'MALLOC_TOP_PAD_', 'MALLOC_MMAP_MAX_',
                        'GLIBC_TUNABLES')


def keep_heap(environ=os.environ) -> str:
    """Keep the memory of each frame's large blocks for the next frame (glibc), unless the user tuned malloc.

    A frame's output table and messages are 1-2 MB blocks. By default glibc maps such blocks fresh and
    returns them (or trims the heap's top) when freed, so every frame pays the page faults of touching
    new pages again: measured 4-5 ms of a 150-agent frame on the 2-core VM (docs/node.md, "Memory").
    With the mmap threshold at 32 MiB and the trim threshold at 256 MiB they are reused instead, as
    ROS 2's real-time guidance configures malloc. Returns what was done, for the log.
    """
    user = [name for name in MALLOC_USER_SETTINGS if environ.get(name)]
    if user:
        return f'user malloc settings ({", ".join(user)})'
    import ctypes
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018  (glibc only)
    except (OSError, AttributeError):
        return 'malloc defaults (not glibc)'
    ok = mallopt(M_MMAP_THRESHOLD, HEAP_MMAP_THRESHOLD) == 1 and mallopt(M_TRIM_THRESHOLD, HEAP_TRIM_THRESHOLD) == 1
    return (f'heap kept (mmap {HEAP_MMAP_THRESHOLD >> 20} MiB, trim {HEAP_TRIM_THRESHOLD >> 20} MiB)' if ok
            else 'malloc defaults (mallopt refused)')


def freeze_start_up() -> str:
    """Collect once, then leave every object alive after start-up out of the cyclic collector's passes.

    Start-up leaves about 200 k objects (numba's kernels, rosbags' types, the model); a full collection
    walks them all, about 105 ms on the 2-core VM, and it comes in the middle of some frame every few
    minutes. Frozen (`gc.freeze`), they are never walked again; what frames allocate is collected as
    before. Returns what was done, for the log."""
    gc.collect()
    gc.freeze()
    return f'{gc.get_freeze_count()} start-up objects frozen'


class StartupError(RuntimeError):
    """The node cannot start: bad parameter, or a map / model file missing or corrupt."""


class _Stop(BaseException):
    """Raised in the main thread by the SIGINT / SIGTERM handler (BaseException: nothing swallows it)."""


# --------------------------------------------------------------------------- header stamp

def header_stamp(raw: bytes | memoryview) -> tuple[int, int]:
    """(sec, nanosec) of a serialized message that starts with a std_msgs/Header (CDR, either endianness)."""
    from flash_ros.ros.codec import header_stamp_offset

    at = header_stamp_offset()  # from std_msgs/Header's definition
    if len(raw) < at + 8:
        raise ValueError(f'message of {len(raw)} bytes is too short for a header')
    little = raw[1] & 1  # encapsulation 0x0000 = CDR_BE, 0x0001 = CDR_LE
    return struct.unpack_from('<iI' if little else '>iI', raw, at)



# --------------------------------------------------------------------------- DDS

def fastdds_profile(environ=os.environ, cwd: Path | None = None) -> str:
    """Give the node's DDS participant a shared-memory segment that fits its messages, unless the user configured DDS.

    Applies to Fast DDS (`RMW_IMPLEMENTATION` unset or `rmw_fastrtps*`) when none of
    FASTDDS_USER_SETTINGS is set and the working directory has no DEFAULT_FASTRTPS_PROFILES.xml
    / DEFAULT_FASTDDS_PROFILES.xml: then FASTDDS_PROFILE is written to a temporary file and
    FASTRTPS_DEFAULT_PROFILES_FILE points to it; the caller restores the environment and deletes
    the file (`fastdds_profile_done`) once the participant exists (Fast DDS reads it once). Only the
    sender's segment matters, so no other process needs a profile. Returns what was done, for the log.
    """
    rmw = environ.get('RMW_IMPLEMENTATION', '')
    if rmw and not rmw.startswith('rmw_fastrtps'):
        return f'not Fast DDS ({rmw})'
    user = [name for name in FASTDDS_USER_SETTINGS if environ.get(name)]
    cwd = Path.cwd() if cwd is None else cwd
    user += [name for name in FASTDDS_USER_FILES if (cwd / name).is_file()]
    if user:
        return f'user profile ({", ".join(user)})'
    try:
        fd, path = tempfile.mkstemp(prefix='flash_ros_fastdds_', suffix='.xml')
        with os.fdopen(fd, 'w') as fh:
            fh.write(FASTDDS_PROFILE)
    except OSError as exc:  # no writable temporary folder: Fast DDS' defaults still work, only slower
        return f'Fast DDS defaults (cannot write the profile: {exc})'
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = path
    return f'shm segment {SHM_SEGMENT_SIZE >> 20} MiB'


def fastdds_profile_done(environ=os.environ) -> None:
    """Undo `fastdds_profile` once the participant exists: environment restored, temporary file deleted."""
    path = environ.get('FASTRTPS_DEFAULT_PROFILES_FILE', '')
    if Path(path).name.startswith('flash_ros_fastdds_'):
        del environ['FASTRTPS_DEFAULT_PROFILES_FILE']
        Path(path).unlink(missing_ok=True)


# --------------------------------------------------------------------------- counters

@dataclass
class Counters:
    """What the node did with its input; published as JSON on ~/debug/counters and logged at exit."""

    received: int = 0  # messages taken from the input queue (each is then answered or rejected)
    answered: int = 0  # frames answered (every enabled output that has a subscriber published)
    rejected: int = 0  # frames skipped (the sum of the rejected_* reasons)
    rejected_decode: int = 0  # not a message of input_type (missing / mistyped fields, bad layout, bad CDR)
    rejected_frame_id: int = 0  # header.frame_id is not map_frame
    rejected_stale: int = 0  # older than max_input_age
    rejected_predict: int = 0  # the predictor raised; its state was reset
    dropped_queue: int = 0  # frames dropped by input_queue (latest: superseded; all: backlog over BACKLOG_LIMIT)
    rows_rejected: int = 0  # object rows dropped by the decoder inside answered frames
    rows_nonfinite: int = 0  # ... rows with NaN / inf
    rows_duplicate: int = 0  # ... rows repeating an id already in the frame (the first is kept)
    rows_not_predicted: int = 0  # ... Autoware objects of a class that is not predicted (pedestrian, unknown)
    rows_gated: int = 0  # object rows rejected by the predictor's gates (the sum of the gate_* reasons)
    gate_nonfinite: int = 0  # ... a NaN / inf the decoder let through (other input paths)
    gate_off_extent: int = 0  # ... position beyond the map's extent plus gates.map_margin
    gate_speed: int = 0  # ... |v| over gates.max_speed
    gate_size: int = 0  # ... length or width outside (0, gates.max_length] / (0, gates.max_width]
    gate_class: int = 0  # ... an object class the predictor does not know
    gate_duplicate: int = 0  # ... an id repeated in the frame (the first is kept)
    gate_over_capacity: int = 0  # ... beyond gates.max_objects (the nearest to the map are kept)
    fresh_tracks: int = 0  # admitted rows that started a fresh track (fresh_jump + fresh_accel)
    fresh_jump: int = 0  # ... jump from the last sample needs more than gates.max_speed
    fresh_accel: int = 0  # ... the history fit needs more than gates.max_accel
    modes_dropped: int = 0  # (agent, goal) modes with a non-finite number, dropped by the output guard
    agents_guarded: int = 0  # agents left with no mode by the guard: given the CV fallback (flagged off_map)
    off_map: int = 0  # agent-frames that got the CV fallback (off the map)
    time_backwards: int = 0  # frames stamped earlier than the previous one
    repeated_stamps: int = 0  # frames with the previous frame's stamp (answered, no reset)
    last_error: str = ''
    extra: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> str:
        doc = {k: v for k, v in self.__dict__.items() if k != 'extra'}
        doc.update(self.extra)
        return json.dumps(doc, sort_keys=True)


class Inbox:
    """The frames waiting for the main thread, under the input_queue policy (thread safe).

    `dropped` and `arrived` only grow (the diagnostics take differences). Policy latest: a frame
    the main thread was idle for (HOLD_MIN_IDLE or longer) is answered while the input thread
    waits (`hold`, until `served`), so that its own Python on the way back to its wait does not
    hold the GIL when the main thread wants to start (with rclpy's executor taking the input,
    about 0.7 ms a frame, measured). Frames that come while the main thread is busy or has only
    just finished are queued without waiting, so a node behind its input still takes every frame
    and answers the newest. Policy all never holds (the input thread keeps draining DDS)."""

    def __init__(self, policy: str) -> None:
        self.latest = policy == 'latest'
        self.items: deque[bytes] = deque()
        self.cond = threading.Condition()
        self.dropped = 0
        self.arrived = 0
        self._idle_since: float | None = None  # when the main thread began to wait in `get`
        self._served = threading.Event()
        self._served.set()

    def put(self, raw: bytes) -> bool:
        """Queue a frame; True if the main thread was idle for it (then `hold` may wait for its answer)."""
        with self.cond:
            self.arrived += 1
            if self.items and (self.latest or len(self.items) >= BACKLOG_LIMIT):
                self.items.popleft()
                self.dropped += 1
            self.items.append(raw)
            since = self._idle_since
            hold = self.latest and since is not None and time.monotonic() - since >= HOLD_MIN_IDLE
            if hold:
                self._served.clear()
            self.cond.notify()
            return hold

    def get(self, timeout: float) -> bytes | None:
        with self.cond:
            if not self.items:
                if self._idle_since is None:  # idle from the first empty get after a frame
                    self._idle_since = time.monotonic()
                self.cond.wait(timeout)
            if not self.items:
                return None
            self._idle_since = None
            return self.items.popleft()

    def served(self) -> None:
        """The main thread is done with the frame it took (called after each): a held callback returns."""
        self._served.set()

    def hold(self, timeout: float = HOLD_LIMIT) -> bool:
        """Wait (input thread) until the main thread has answered what it was idle for; False on timeout."""
        return self._served.wait(timeout)

    def empty(self) -> bool:
        return not self.items


# --------------------------------------------------------------------------- parameters

def _descriptor(name: str, default: Any, doc: str, lo: Any, hi: Any):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    desc = ParameterDescriptor(description=doc or name, read_only=True)
    if isinstance(default, bool):
        return desc
    if isinstance(default, float) and lo is not None and hi is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    elif isinstance(default, int) and lo is not None and hi is not None:
        desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
    if lo is not None and hi is not None:
        desc.additional_constraints = f'{lo} <= {name} <= {hi}'
    return desc


def declare_parameters(node) -> tuple[PredictorConfig, dict[str, Any]]:
    """Declare every config field and node parameter with a descriptor; validate; return (cfg, node params).

    Defaults come from the config dataclasses (the paper's values); the params file
    overrides them. Any bad value stops the start-up with the parameter's name.
    """
    from rclpy.exceptions import ParameterException

    def declare(name: str, default: Any, desc) -> Any:
        try:
            return node.declare_parameter(name, default, desc).value
        except ParameterException as exc:
            raise StartupError(f'parameter {name}: {exc}') from None

    flat = {}
    for name, spec in field_specs().items():
        meta = spec.metadata
        flat[name] = declare(name, spec.default, _descriptor(name, spec.default, meta.get('doc', ''),
                                                                meta.get('min'), meta.get('max')))
    node_values = {}
    for name, (default, doc, bounds) in NODE_PARAM_SPECS.items():
        lo, hi = bounds if bounds else (None, None)
        node_values[name] = declare(name, default, _descriptor(name, default, doc, lo, hi))
    _check_unknown(node, set(flat) | set(node_values) | {'use_sim_time', 'start_type_description_service'})
    try:
        cfg = from_flat(flat, f'node {node.get_name()!r} parameters')
    except ConfigError as exc:
        raise StartupError(str(exc)) from None
    return cfg, node_values


def _check_unknown(node, declared: set[str]) -> None:
    """Fail on a params-file name that looks like ours but is not (a typo or a stale setting).

    rclpy keeps the values it was given in `_parameter_overrides` (no public accessor).
    Silently ignoring `inference.sigma_z` would hide a bug, so a name in one of our groups
    (`trajectory.`, `inference.`, ...) or close to a known name stops the start-up; other
    names (a shared `/**:` section meant for other nodes) are only logged.
    """
    unknown = sorted(set(getattr(node, '_parameter_overrides', {})) - declared)
    groups = {name.split('.')[0] for name in declared if '.' in name}
    ours = []
    for name in unknown:
        close = difflib.get_close_matches(name, sorted(declared), n=1, cutoff=0.8)
        if name.split('.')[0] in groups or close:
            ours.append(f'{name} (did you mean {close[0]}?)' if close else name)
        else:
            node.get_logger().warning(f'ignoring parameter {name!r}: not a parameter of this node')
    if ours:
        raise StartupError(f'unknown parameter(s) for node {node.get_name()!r}: {", ".join(ours)} '
                           f'(see config/predictor.yaml for the known ones)')


def _cmdline_params(args: Sequence[str]) -> dict[str, str]:
    """name -> value text of the `-p name:=value` / `--param name:=value` rules of the --ros-args sections."""
    out, inside, i = {}, False, 0
    while i < len(args):
        a = args[i]
        if a == '--ros-args':
            inside = True
        elif a == '--':
            inside = False
        elif inside and a in ('-p', '--param') and i + 1 < len(args):
            name, sep, value = args[i + 1].partition(':=')
            if sep:
                out[name.split(':')[-1]] = value  # `node:name:=value` applies to this node too
            i += 1
        i += 1
    return out


def check_cmdline_types(node, args: Sequence[str]) -> None:
    """Fail on a `-p name:=value` whose type is not the parameter's.

    rcl silently keeps the params file's value when both are keyed `/**` and the types differ
    (checked with rclpy 7.1.6), so without this `-p qos_depth:=1.5` would be ignored.
    """
    import yaml

    for name, text in _cmdline_params(args).items():
        if not node.has_parameter(name):
            continue
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = text
        have = node.get_parameter(name).value
        if type(value) is not type(have) and not (isinstance(have, str) and value is None):
            raise StartupError(f'parameter {name}: -p {name}:={text} is a {type(value).__name__}, the parameter is '
                               f'a {type(have).__name__} (value in use: {have!r})')


# --------------------------------------------------------------------------- predictor

def load_predictor(cfg: PredictorConfig):
    """Load map and weights, then build the Predictor; every failure names the file.

    Done before the node creates any publisher or subscription, so a bad install or
    a wrong path ends the process at once instead of a node that never answers.
    """
    from flash_ros.predictor import Predictor

    roadmap = _load_roadmap(cfg)
    model = _load_model(cfg) if cfg.method == 'flash' else None
    try:
        return Predictor(cfg, roadmap=roadmap, model=model)
    except (OSError, ValueError, RuntimeError) as exc:
        raise StartupError(f'cannot build the predictor: {exc}') from None


def _load_roadmap(cfg: PredictorConfig):
    from flash_ros.map.roadmap import load_for_config

    what = cfg.map_path or f'bundled map of site {cfg.site!r}'
    if cfg.map_path and not Path(cfg.map_path).is_file():
        raise StartupError(f'map file not found: {cfg.map_path} (parameter map_path)')
    try:
        return load_for_config(cfg)  # the projector settings of a Lanelet2 map too
    except Exception as exc:  # parsers raise many types for a corrupt file; all mean "unusable map"
        raise StartupError(f'cannot load map {what}: {type(exc).__name__}: {exc}') from None


def _load_model(cfg: PredictorConfig):
    from flash_ros.profiles.experts import ProfileModel

    what = cfg.model_dir or 'the bundled weights'
    if cfg.model_dir and not Path(cfg.model_dir).is_dir():
        raise StartupError(f'model folder not found: {cfg.model_dir} (parameter model_dir)')
    try:
        return ProfileModel.load(cfg.model_dir or None)
    except Exception as exc:  # ModelError names the file; anything else is still a broken model
        raise StartupError(f'cannot load model {what}: {exc}') from None


# --------------------------------------------------------------------------- the node

def autoware_available() -> bool:
    """True if autoware_perception_msgs (Autoware's package, sourced or built by `make build`) is importable."""
    try:
        import autoware_perception_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


def check_node_params(params: dict[str, Any]) -> None:
    """Values of the string parameters (their type is checked by rclpy)."""
    if params['input_type'] not in INPUT_TYPES:
        raise StartupError(f'parameter input_type: {params["input_type"]!r} is not one of {", ".join(INPUT_TYPES)}')
    if params['input_queue'] not in INPUT_QUEUES:
        raise StartupError(f'parameter input_queue: {params["input_queue"]!r} is not one of '
                           f'{", ".join(INPUT_QUEUES)}')
    if not params['map_frame']:
        raise StartupError('parameter map_frame: empty')
    if params['publish_modes'] not in PUBLISH_MODES:
        raise StartupError(f'parameter publish_modes: {params["publish_modes"]!r} is not one of '
                           f'{", ".join(PUBLISH_MODES)}')
    if params['input_type'] == 'autoware' and not autoware_available():
        raise StartupError('parameter input_type: autoware needs the autoware_perception_msgs package, which is not '
                           'importable (source the Autoware workspace before this one)')


class PredictorNode:
    """rclpy plumbing around a Predictor: queue in the input thread (`read_input`), process in `run`."""

    def __init__(self, node, predictor, cfg: PredictorConfig, params: dict[str, Any]) -> None:
        from flash_msgs.msg import PredictedAgents
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2
        from std_msgs.msg import Float64, String
        from visualization_msgs.msg import MarkerArray

        from flash_ros.ros import autoware, codec, diagnostics, markers, typed

        check_node_params(params)
        self.node, self.predictor, self.cfg = node, predictor, cfg
        self.codec, self.markers, self.typed, self.autoware, self.diag = codec, markers, typed, autoware, diagnostics
        self._Float64, self._String = Float64, String
        self.log = node.get_logger()
        self.publish_markers = bool(params['publish_markers'])
        self.publish_table = bool(params['publish_table'])
        self.publish_objects = bool(params['publish_objects'])
        #: modes per agent kept in every output (None: all)
        self.keep_modes = {'all': None, 'most_likely': 1}.get(params['publish_modes'], int(params['publish_top_k']))
        self.input_type = params['input_type']
        self.map_frame = params['map_frame']
        self.max_input_age = float(params['max_input_age'])
        depth = int(params['qos_depth'])
        reliable = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
        self.counters = Counters()
        self.inbox = Inbox(params['input_queue'])
        self.input_error = ''  # why `read_input` stopped, if it did before the node was stopped
        self._last_stamp: float | None = None
        self._lock = threading.Lock()
        self.window = diagnostics.Window()
        self._diag_mark = (0, 0)  # inbox (dropped, arrived) at the last diagnostics message
        self.uuid_ids = autoware.UuidIds(drop_after=cfg.drop_after)
        self.extras = autoware.Extras()
        self.pub_objects = node.create_publisher(PredictedAgents, OBJECTS_TOPIC, reliable)
        self.pub_predictions = node.create_publisher(PointCloud2, PREDICTIONS_TOPIC, reliable)
        self.pub_autoware = None
        if params['publish_autoware'] and autoware_available():
            from autoware_perception_msgs.msg import PredictedObjects

            self.pub_autoware = node.create_publisher(PredictedObjects, AUTOWARE_TOPIC, reliable)
        self.pub_markers = node.create_publisher(MarkerArray, MARKERS_TOPIC, reliable)
        self.pub_processing = node.create_publisher(Float64, PROCESSING_TOPIC, reliable)
        self.pub_age = node.create_publisher(Float64, AGE_TOPIC, reliable)
        self.pub_counters = node.create_publisher(String, COUNTERS_TOPIC, latched)
        from diagnostic_msgs.msg import DiagnosticArray

        self.pub_diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        if self.input_type == 'autoware':
            from autoware_perception_msgs.msg import TrackedObjects

            autoware.register(codec.TYPESTORE)
            in_type = TrackedObjects
        elif self.input_type == 'flash':
            from flash_msgs.msg import TrackedObjects as FlashTrackedObjects

            in_type = FlashTrackedObjects
        else:
            in_type = PointCloud2
        self.sub = node.create_subscription(in_type, INPUT_TOPIC, self._on_objects, reliable, raw=True,
                                            callback_group=_input_group())
        self.diag_timer = node.create_timer(DIAGNOSTICS_PERIOD, self.publish_diagnostics)
        self._publish_counters()

    # input thread: queue, and wait while the main thread answers a frame it was idle for (see Inbox)
    def _on_objects(self, raw: bytes) -> None:
        if self.inbox.put(raw):
            self.inbox.hold()

    def read_input(self, stop: threading.Event) -> None:
        """The input thread: wait for the input subscription alone, take each message raw into `_on_objects`, and
        run its QoS event callbacks (rclpy's incompatible-QoS warning), until `stop` is set.

        An rcl wait set of that one subscription (rclpy's own `wait_for_message` waits the same way) instead of
        the executor: rclpy's executor runs about 0.3 ms of Python per message before the callback (a 7 kB
        message: 0.46 against 0.15 ms from publish to the callback, measured), more in a node with services
        and timers, and every frame waited for it. Its callback group (`_input_group`) keeps the executor off
        the subscription and its events: with its events in the executor's wait set, rmw_fastrtps woke the
        executor instead of this thread (3.9 ms publish to callback, measured)."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        sub, events = self.sub, list(self.sub.event_handlers)
        try:
            waits = _rclpy.WaitSet(1, 0, 0, 0, 0, len(events), self.node.context.handle)
            while not stop.is_set():
                with sub.handle:
                    waits.clear_entities()
                    waits.add_subscription(sub.handle)
                    for event in events:
                        event.add_to_wait_set(waits)
                    waits.wait(INPUT_WAIT_NS)
                    taken = (sub.handle.take_message(sub.msg_type, True)
                             if sub.handle.pointer in waits.get_ready_entities('subscription') else None)
                    happened = [(e, e.take_data()) for e in events if e.is_ready(waits)]
                if taken is not None:
                    self._on_objects(taken[0])
                for event, data in happened:
                    if data:
                        event.callback(data)
        except Exception as exc:  # rcl failed under us: a node that takes no input must not look alive
            if not stop.is_set():
                self.input_error = f'{type(exc).__name__}: {exc}'
                self.log.fatal(f'the input thread stopped: {self.input_error}; the node exits')
                stop.set()

    def publish_diagnostics(self) -> None:
        """Grade the window since the last call and publish it on /diagnostics (executor thread, 1 Hz)."""
        with self._lock:
            w, self.window = self.window, self.diag.Window()
            dropped, arrived = self.inbox.dropped, self.inbox.arrived
            w.dropped, w.arrived = dropped - self._diag_mark[0], arrived - self._diag_mark[1]
            self._diag_mark = (dropped, arrived)
        msg = self.diag.diagnostic_array(self.diag.grade(w), node_name=self.node.get_name(),
                                         stamp=self.node.get_clock().now().to_msg())
        self.pub_diagnostics.publish(msg)

    def run(self, stop: threading.Event) -> None:
        """Process queued frames until `stop` is set (or _Stop is raised by a signal)."""
        while not stop.is_set():
            raw = self.inbox.get(timeout=0.1)
            if raw is not None:
                try:
                    self.process(raw)
                finally:
                    self.inbox.served()

    def _decode(self, raw: bytes, stats: dict):
        if self.input_type == 'table':
            return self.codec.decode_objects(raw, stats=stats, what='~/input/objects')
        if self.input_type == 'flash':
            return self.typed.decode_tracked_objects(raw, stats=stats, what='~/input/objects')
        return self.autoware.decode_tracked(raw, self.uuid_ids, stats=stats, extras=self.extras,
                                            what='~/input/objects')

    def process(self, raw: bytes) -> bool:
        """Decode, check, predict, publish one frame; False (and counted by reason) if it was rejected."""
        c = self.counters
        c.received += 1
        t0 = time.perf_counter()
        stats: dict[str, int] = {}
        try:
            stamp = header_stamp(raw)
            frame = self._decode(raw, stats)
        except (self.codec.CodecError, ValueError, struct.error) as exc:
            return self._reject('decode', f'frame {c.received} rejected: {exc}')
        if frame.frame_id != self.map_frame:
            return self._reject('frame_id', f'frame {c.received} (stamp {frame.stamp:.3f}) is in frame '
                                f'{frame.frame_id!r}, the map is in {self.map_frame!r} (parameter map_frame): '
                                f'not predicted')
        now = self._clock_ns()
        age_ms = (now - (stamp[0] * 1_000_000_000 + stamp[1])) * 1e-6
        if self.max_input_age > 0 and age_ms > self.max_input_age * 1e3:
            return self._reject('stale', f'frame {c.received} (stamp {frame.stamp:.3f}) is {age_ms / 1e3:.3f} s old, '
                                f'over max_input_age {self.max_input_age} s')
        c.rows_rejected += stats.get('rejected', 0)
        c.rows_nonfinite += stats.get('nonfinite', 0)
        c.rows_duplicate += stats.get('duplicates', 0)
        c.rows_not_predicted += stats.get('not_predicted', 0)
        if stats.get('rejected'):
            self.log.warning(f'stamp {frame.stamp:.3f}: dropped {stats["rejected"]} of {stats["received"]} objects '
                             f'({stats.get("nonfinite", 0)} non-finite, {stats.get("duplicates", 0)} duplicate ids, '
                             f'{stats.get("bad_id", 0)} negative ids, {stats.get("not_predicted", 0)} of a class '
                             f'that is not predicted)', throttle_duration_sec=LOG_THROTTLE)
        if self._last_stamp is not None and frame.stamp < self._last_stamp:
            c.time_backwards += 1
            self.log.warning(f'time went backwards: {frame.stamp:.3f} after {self._last_stamp:.3f} '
                             f'(the predictor resets its agent history)', throttle_duration_sec=LOG_THROTTLE)
        elif self._last_stamp is not None and frame.stamp == self._last_stamp:
            c.repeated_stamps += 1
        self._last_stamp = frame.stamp
        try:
            pred = self.predictor.predict(frame)  # its state for the next frame is kept once published (commit)
            pred.frame_id = frame.frame_id
            outputs = self._encode(pred, frame, stamp, subscribed_only=True)
        except Exception as exc:  # a bug or an unforeseen input must not take the node down
            return self._predict_failed(exc, frame)
        for pub, data in outputs:
            pub.publish(data)
        try:
            self.predictor.commit()
        except Exception as exc:  # noqa: BLE001 - as above; this frame is answered, the next one starts afresh
            self.predictor.reset()
            c.last_error = f'keeping the predictor state after frame {c.received} failed: {type(exc).__name__}: {exc}'
            self.log.error(f'{c.last_error}; state reset', throttle_duration_sec=LOG_THROTTLE)
        c.answered += 1
        gated = self._count_gates(stats, frame.stamp)
        off = int(getattr(self.predictor, 'last_fallback', 0)) if self.cfg.method == 'flash' else 0
        c.off_map += off
        reason = getattr(self.predictor, 'last_reset', '')
        if reason:
            self.log.info(f'stamp {frame.stamp:.3f}: predictor state reset: {reason}',
                          throttle_duration_sec=LOG_THROTTLE)
        processing_ms = (time.perf_counter() - t0) * 1e3
        self.pub_processing.publish(self._Float64(data=processing_ms))
        self.pub_age.publish(self._Float64(data=age_ms))
        with self._lock:
            w = self.window
            w.received += 1
            w.processing_ms.append(processing_ms)
            w.age_ms.append(age_ms)
            w.stamps.append(frame.stamp)
            w.agents += int(frame.objects.size)
            w.off_map += off
            w.rows += int(stats.get('received', frame.objects.size))
            for reason in ('nonfinite', 'duplicates', 'bad_id', 'not_predicted'):
                w.rows_rejected[f'decoder_{reason}'] += int(stats.get(reason, 0))
            for reason, n in gated.items():
                w.rows_rejected[reason] += n
            w.fresh_tracks += int(self.predictor.last_gates['fresh_jump'] + self.predictor.last_gates['fresh_accel'])
            w.modes_dropped += int(self.predictor.last_dropped)
            w.guarded += int(self.predictor.last_guarded)
        if abs(age_ms) > AGE_WARNING * 1e3:
            self.log.warning(f'input stamps are {age_ms / 1e3:.1f} s from the node clock: replaying a bag? '
                             f'run with use_sim_time:=true and `replay --clock`', throttle_duration_sec=60.0)
        if self.publish_markers and self.inbox.empty() and self.pub_markers.get_subscription_count():
            # visualisation is best effort: skipped while frames are waiting, never delays predictions
            self.pub_markers.publish(self.markers.encode_markers(pred, stamp))
        self._publish_counters()
        return True

    def _predict_failed(self, exc: Exception, frame) -> bool:
        """The predictor raised on `frame`: its state is reset, the frame counted as rejected (reason predict)."""
        self.predictor.reset()
        where = traceback.extract_tb(exc.__traceback__)[-1]
        return self._reject('predict', f'frame {self.counters.received} (stamp {frame.stamp:.3f}, '
                            f'{frame.objects.size} objects) failed in the predictor at {Path(where.filename).name}:'
                            f'{where.lineno}, state reset: {type(exc).__name__}: {exc}')

    def _clock_ns(self) -> int:
        """The node clock [ns]. With use_sim_time it reads 0 until the first /clock message, which the executor
        takes while the input thread takes the frames: a replay's first frame can overtake the /clock published
        before it, so a frame that finds the clock not started waits for it (at most SIM_CLOCK_WAIT s)."""
        clock = self.node.get_clock()
        now = clock.now().nanoseconds
        if now == 0 and self.node.get_parameter('use_sim_time').value:
            end = time.monotonic() + SIM_CLOCK_WAIT
            while now == 0 and time.monotonic() < end:
                time.sleep(0.001)
                now = clock.now().nanoseconds
        return now

    def _count_gates(self, stats: dict[str, int], stamp: float) -> dict[str, int]:
        """Add the predictor's gate and guard counts of the last step to the counters; {gate_<reason>: rows}."""
        from flash_ros import gates

        c, p = self.counters, self.predictor
        out = {}
        for reason in gates.REASONS:
            n = int(p.last_gates[reason])
            out[f'gate_{reason}'] = n
            setattr(c, f'gate_{reason}', getattr(c, f'gate_{reason}') + n)
        c.rows_gated += sum(out.values())
        c.fresh_jump += int(p.last_gates['fresh_jump'])
        c.fresh_accel += int(p.last_gates['fresh_accel'])
        c.fresh_tracks = c.fresh_jump + c.fresh_accel
        c.modes_dropped += int(p.last_dropped)
        c.agents_guarded += int(p.last_guarded)
        parts = [f'{n} {r[5:]}' for r, n in out.items() if n]
        parts += [f'{p.last_gates[r]} {r}' for r in gates.FRESH_REASONS if p.last_gates[r]]
        parts += [f'{n} {what}' for n, what in ((p.last_dropped, 'non-finite modes dropped'),
                                                 (p.last_guarded, 'agents given the CV fallback by the guard')) if n]
        if parts:
            self.log.warning(f'stamp {stamp:.3f}: {", ".join(parts)} (of {stats.get("received", "?")} rows; '
                             f'docs/node.md, "Gates")', throttle_duration_sec=LOG_THROTTLE)
        return out

    def _encode(self, pred, frame, stamp: tuple[int, int], *, subscribed_only: bool = False
                ) -> list[tuple[Any, bytes]]:
        """The enabled outputs of one frame as (publisher, CDR bytes); all encoded before any is published.
        `subscribed_only` (every frame): only those with a subscriber, as the Autoware output always (a stack
        reads one of the three; a frame's unread outputs cost about 1.5 ms of encoding and publishing)."""
        out = []
        steps = self.typed.steps_of(pred.table)
        if self.keep_modes is not None:  # smaller messages: only the most probable modes of each agent
            pred = replace(pred, table=top_modes(pred.table, steps, self.keep_modes))

        def wanted(pub) -> bool:
            return not subscribed_only or pub.get_subscription_count() > 0

        if self.publish_objects and wanted(self.pub_objects):
            out.append((self.pub_objects, self.typed.encode_predicted_agents(
                pred, self.predictor.last_agents, self.predictor.last_objects, header_stamp=stamp, steps=steps,
                output_dt=self.cfg.output_dt, fallback_off_map=self.cfg.method == 'flash')))
        if self.publish_table and wanted(self.pub_predictions):
            out.append((self.pub_predictions, self.codec.encode_predictions(pred, header_stamp=stamp)))
        if self.pub_autoware is not None and self.pub_autoware.get_subscription_count():  # built only when wanted
            out.append((self.pub_autoware, self.autoware.encode_predicted_objects(
                pred, frame.objects, self.uuid_ids, header_stamp=stamp, steps=steps,
                output_dt=self.cfg.output_dt, extras=self.extras if self.input_type == 'autoware' else None)))
        return out

    def warm_io(self) -> float:
        """Decode a synthetic frame of the input type and encode every output of its prediction, publishing
        nothing: the first call of each (rosbags generates the deserializer, the writers derive their layouts) is
        paid at start-up instead of by the first real frame (about 0.15 s). The node's counters, UUID table and
        predictor state are left as they were. Returns the seconds spent."""
        t0 = time.perf_counter()
        frame = self.predictor.warm_frame(0)
        frame.frame_id = self.map_frame
        ids, extras = self.autoware.UuidIds(drop_after=self.cfg.drop_after), self.autoware.Extras()
        if self.input_type == 'table':  # our own layout (codec._own_layout), and the generic path of any other
            raw = self.codec.encode_objects(frame)
            self.codec.decode_objects_msg(self.codec.deserialize(raw, self.codec.POINTCLOUD2))
            frame = self.codec.decode_objects(raw)
        elif self.input_type == 'flash':
            frame = self.typed.decode_tracked_objects(self.typed.encode_tracked_objects(frame))
        else:
            frame = self.autoware.decode_tracked(self.autoware.encode_tracked_objects(frame), ids, extras=extras)
        try:
            pred = self.predictor.step(frame)
            pred.frame_id = frame.frame_id
            stamp = (0, 0)
            self._encode(pred, frame, stamp)
            steps = self.typed.steps_of(pred.table)
            if self.pub_autoware is not None:
                self.autoware.encode_predicted_objects(pred, frame.objects, ids, header_stamp=stamp, steps=steps,
                                                       output_dt=self.cfg.output_dt, extras=extras)
            if self.publish_markers:
                self.markers.encode_markers(pred, stamp)
        finally:
            self.predictor.reset()
        return time.perf_counter() - t0

    def _reject(self, reason: str, message: str) -> bool:
        c = self.counters
        c.rejected += 1
        setattr(c, f'rejected_{reason}', getattr(c, f'rejected_{reason}') + 1)
        with self._lock:
            self.window.received += 1
            self.window.rejected[reason] += 1
        c.last_error = message[:500]
        if reason == 'frame_id':
            self.log.warning(message, throttle_duration_sec=LOG_THROTTLE)
        else:
            self.log.error(message, throttle_duration_sec=LOG_THROTTLE)
        self._publish_counters()
        return False

    def _publish_counters(self) -> None:
        self.counters.dropped_queue = self.inbox.dropped
        self.pub_counters.publish(self._String(data=self.counters.to_json()))


# --------------------------------------------------------------------------- main

def _input_group():
    """The callback group of the input subscription and its QoS event handlers: the executor runs none of them
    (`read_input` waits for them all)."""
    from rclpy.callback_groups import CallbackGroup

    class InputGroup(CallbackGroup):
        def can_execute(self, entity) -> bool:
            return False

        def beginning_execution(self, entity) -> bool:
            return False

        def ending_execution(self, entity) -> None:
            pass

    return InputGroup()


def _parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog='predictor',
        description='Flash motion predictor node: ~/input/objects (PointCloud2) -> ~/output/predictions. '
                    'Parameters: --ros-args --params-file config/predictor.yaml [-p name:=value]. See docs/node.md.')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script `predictor`: 0 on SIGINT / SIGTERM, 1 if it cannot start (message names the cause)."""
    args = list(sys.argv if argv is None else argv)
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        if not stop.is_set():
            stop.set()
            raise _Stop()  # interrupts start-up (imports, map, weights) or a long frame at once

    def quiet_stop(unraisable) -> None:
        # a signal that lands inside a callback Python does not propagate from (a weakref or an import-lock
        # clean-up) has its _Stop swallowed and printed as "Exception ignored"; `stop` is set, so the node still
        # stops at the next check: nothing to report
        if not isinstance(unraisable.exc_value, _Stop):
            sys.__unraisablehook__(unraisable)

    sys.unraisablehook = quiet_stop
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = executor = spinner = reader = app = None
    dds = ''
    rclpy = None
    heap = keep_heap()
    try:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rclpy.utilities import remove_ros_args

        try:
            _parse_args(remove_ros_args(args)[1:])
            try:
                dds = fastdds_profile()
                rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
                node = rclpy.create_node(NODE_NAME)  # creates the DDS participant: the profile is read
            finally:
                fastdds_profile_done()
        except Exception as exc:  # malformed --ros-args, bad remap or node name: rcl says what
            raise StartupError(f'ROS initialisation failed: {exc}') from None
        cfg, params = declare_parameters(node)
        check_cmdline_types(node, args)
        predictor = load_predictor(cfg)
        app = PredictorNode(node, predictor, cfg, params)
        io_seconds = app.warm_io()
        frozen = freeze_start_up()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, name='executor', daemon=True)
        spinner.start()
        reader = threading.Thread(target=app.read_input, args=(stop,), name='input', daemon=True)
        reader.start()
        node.get_logger().info(
            f'ready: method={cfg.method} site={cfg.site} map={cfg.map_path or "bundled"} '
            f'model={cfg.model_dir or "bundled"} qos_depth={params["qos_depth"]} '
            f'use_sim_time={node.get_parameter("use_sim_time").value} dds={dds} heap={heap} '
            f'warm={predictor.warm_seconds + io_seconds:.2f}s gc={frozen}')
        app.run(stop)
        return 1 if app.input_error else 0
    except _Stop:
        if app is not None:
            node.get_logger().info(f'stopping on signal; counters {app.counters.to_json()}')
        return 0
    except StartupError as exc:
        msg = f'cannot start: {exc}'
        if node is not None:
            node.get_logger().fatal(msg)
        else:
            print(f'predictor: {msg}', file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second signal must not interrupt the clean-up
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        stop.set()
        if reader is not None:  # out of its wait set before the subscription goes
            reader.join(timeout=1.0)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if rclpy is not None:
            rclpy.try_shutdown()
        if spinner is not None:
            spinner.join(timeout=1.0)


if __name__ == '__main__':
    sys.exit(main())
