"""Process level: the installed `replay` plays a bundled bag into the installed `predictor` over DDS.

The node is started with the installed params file (share/flash_ros/config/predictor.yaml,
site from the bag's metadata); a probe records every prediction message. Then:
- one prediction message per input frame, in order, each with the input's exact stamp;
- the recorded tables equal an offline Predictor run on the same bag frames, decoded by the
  same codec and built by the same loader as the node (`flash_ros.ros.node.load_predictor`);
- with use_sim_time and `replay --clock` the node's clock follows the bag time.
"""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from node_support import INPUT, NodeProcess, Probe, installed, installed_params

from flash_ros.config import load_config
from flash_ros.ros import bag as bagio
from flash_ros.ros import codec
from flash_ros.ros.node import header_stamp, load_predictor

pytestmark = pytest.mark.ros

#: The bundled bag the process test plays (committed under bags/, installed under share/flash_ros/bags/).
BAG = 'i80_real_scene'
RATE = 4.0
#: Keep-last depth of the node's queues in these tests. The default (10) is one second at 10 Hz; the
#: test plays 4x faster on a shared 2-core machine where the probe can stall for longer, and a
#: reliable keep-last writer drops what a stalled reader has not acknowledged within the depth.
QOS_DEPTH = 100


@pytest.fixture(scope='module')
def bundled_bag(repo_root: Path) -> Path:
    path = repo_root / 'bags' / BAG
    if not (path / 'metadata.yaml').is_file():
        pytest.fail(f'{path}: bundled bag missing (make bags)')
    return path


def _replay(bag: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [str(installed('replay')), str(bag), '--rate', str(RATE), '--topics', bagio.OBJECTS_TOPIC,
           '--topic-remap', f'{bagio.OBJECTS_TOPIC}:={INPUT}', '--wait-for-subscribers', '1',
           '--wait-timeout', '60', '--ack-timeout', '60', *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=os.environ.copy())


def _play(bag: Path, tmp: Path, *node_args: str, replay_args: tuple[str, ...] = ()):
    site = bagio.read_metadata(bag)['site']
    inputs = [m.data for m in bagio.read_raw(bag, [bagio.OBJECTS_TOPIC])]
    # replay: every frame answered in order (the node's default `latest` is for live stacks)
    node = NodeProcess(tmp, '-p', f'site:={site}', '-p', f'qos_depth:={QOS_DEPTH}', '-p', 'input_queue:=all',
                       *node_args)
    probe = None
    try:
        node.wait_ready()
        probe = Probe()
        probe.wait_connected()
        done = _replay(bag, *replay_args)
        assert done.returncode == 0, f'replay failed ({done.returncode}):\n{done.stderr}'
        probe.wait_for(lambda: len(probe.predictions) >= len(inputs), 300.0, f'{len(inputs)} predictions')
        time.sleep(0.5)  # nothing more may arrive
        with probe.lock:
            recorded = list(probe.predictions)
            ages = list(probe.age)
            counters = dict(probe.counters)
        assert node.alive(), node.log()
        return site, inputs, recorded, ages, counters, node.log()
    finally:
        if probe is not None:
            probe.close()
        node.close()


@pytest.fixture(scope='module')
def played(bundled_bag, tmp_path_factory):
    return _play(bundled_bag, tmp_path_factory.mktemp('replay'))


def test_node_answers_every_bag_frame_with_its_stamp(played):
    site, inputs, recorded, ages, counters, log = played
    assert len(inputs) > 10
    assert len(recorded) == len(inputs)
    assert [header_stamp(r) for r in recorded] == [header_stamp(r) for r in inputs]
    assert counters['answered'] == len(inputs) and counters['rejected'] == 0
    assert 'Traceback' not in log


def test_node_predictions_equal_offline_predictor(played):
    site, inputs, recorded, ages, counters, log = played
    cfg = load_config(installed_params(), overrides={'site': site})
    predictor = load_predictor(cfg)
    n_rows = 0
    for k, (raw_in, raw_out) in enumerate(zip(inputs, recorded, strict=True)):
        want = predictor.step(codec.decode_objects(raw_in)).table
        got = codec.decode_predictions(raw_out).table
        assert got.dtype == want.dtype
        assert got.shape == want.shape, f'frame {k}: {got.shape} rows from the node, {want.shape} offline'
        for name in want.dtype.names:
            np.testing.assert_array_equal(got[name], want[name], err_msg=f'frame {k}, field {name}')
        n_rows += got.size
    assert n_rows > 0


def test_node_follows_replayed_clock_with_use_sim_time(bundled_bag, tmp_path):
    site, inputs, recorded, ages, counters, log = _play(bundled_bag, tmp_path, '-p', 'use_sim_time:=true',
                                                        replay_args=('--clock',))
    assert len(recorded) == len(inputs) == len(ages)
    assert 'use_sim_time=True' in log
    # with the wall clock the age would be the years since the recording; with /clock it is a few frames
    wall_age_ms = (time.time() - header_stamp(inputs[-1])[0]) * 1e3
    assert abs(wall_age_ms) > 3.6e6, 'test data stamped within the last hour: cannot tell the clocks apart'
    assert max(abs(a) for a in ages) < 60_000, f'node clock does not follow /clock: ages {ages[:5]}...'
