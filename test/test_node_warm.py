"""The node's start-up warm-up of its input decoder and output encoders (`PredictorNode.warm_io`): it leaves no
trace, so the first real frame is predicted and encoded exactly as without it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from node_support import in_process_nodes

from flash_ros.frame import Frame
from flash_ros.ros import bag as bagio

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.ros


@pytest.fixture(scope='module')
def frames():
    return list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))[:3]


@pytest.mark.parametrize('input_type', ['table', 'flash', 'autoware'])
def test_warm_io_leaves_counters_ids_and_the_predictor_as_they_were(frames, input_type):
    with in_process_nodes(f'warm_{input_type}') as make:
        warmed, cold = make(input_type=input_type), make(input_type=input_type)
        counters = warmed.counters.to_json()
        seconds = warmed.warm_io()
        assert seconds > 0
        assert warmed.counters.to_json() == counters
        assert warmed.uuid_ids.ids == {} and len(warmed.extras) == 0
        assert warmed.predictor.last_agents is None and warmed._last_stamp is None
        for f in frames:
            frame = Frame(f.stamp, f.objects, f.frame_id)
            a, b = warmed.predictor.step(frame), cold.predictor.step(frame)
            assert np.array_equal(a.table, b.table)
            stamp = (int(f.stamp), 0)
            assert [d for _, d in warmed._encode(a, frame, stamp)] == [d for _, d in cold._encode(b, frame, stamp)]
