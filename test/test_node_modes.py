"""publish_modes: all | top_k | most_likely. The mode selection (frame.top_modes) against a plain per-agent
ranking on real I-80 predictions, and the node's outputs (typed and table) with each setting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from node_support import in_process_nodes

from flash_ros.config import PredictorConfig
from flash_ros.frame import Frame, most_likely_rows, top_modes
from flash_ros.predictor import Predictor
from flash_ros.ros import bag as bagio
from flash_ros.ros import codec

ROOT = Path(__file__).resolve().parents[1]
STEPS = 50


@pytest.fixture(scope='module')
def scene():
    frames = list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))
    pred = Predictor(PredictorConfig(site='i80'))
    for f in frames[:20]:
        out = pred.step(f)
    return out, frames[19]


def _plain_top(table: np.ndarray, k: int) -> set[tuple[int, int]]:
    """(id, goal) of each agent's k most probable goals, ties to the lower goal id: one agent at a time."""
    first = table.reshape(-1, STEPS)[:, 0]
    keep = set()
    for agent in np.unique(first['id']):
        rows = first[first['id'] == agent]
        ranked = sorted(zip(rows['probability'].tolist(), rows['goal'].tolist(), strict=True),
                        key=lambda pg: (-pg[0], pg[1]))
        keep |= {(int(agent), g) for _, g in ranked[:k]}
    return keep


@pytest.mark.parametrize('k', [1, 2, 3])
def test_top_modes_keeps_each_agents_most_probable_goals_in_table_order(scene, k):
    table = scene[0].table
    got = top_modes(table, STEPS, k)
    first = got.reshape(-1, STEPS)[:, 0]
    assert {(int(i), int(g)) for i, g in zip(first['id'], first['goal'], strict=True)} == _plain_top(table, k)
    assert np.array_equal(np.lexsort((got['t'], got['goal'], got['id'])), np.arange(got.size))  # (id, goal, t)
    if k == 1:
        assert np.array_equal(got, most_likely_rows(table))
    assert got.size < table.size  # the real scene has agents with more than 3 goals


def test_top_modes_with_k_above_every_goal_count_is_the_table(scene):
    table = scene[0].table
    assert top_modes(table, STEPS, 64) is table


@pytest.fixture(scope='module')
def node_factory():
    from flash_ros.ros import node as node_mod

    with in_process_nodes('modes_predictor') as make:
        yield make, node_mod


@pytest.mark.parametrize('modes, top_k, k', [('all', 3, None), ('top_k', 2, 2), ('most_likely', 3, 1)])
@pytest.mark.ros
def test_node_outputs_carry_the_chosen_modes(node_factory, scene, modes, top_k, k):
    from flash_ros.ros import typed

    make, _ = node_factory
    app = make(publish_modes=modes, publish_top_k=top_k)
    frames = list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))[:20]
    for f in frames[:-1]:
        app.predictor.step(f)
    frame = Frame(frames[-1].stamp, frames[-1].objects, frames[-1].frame_id)
    pred = app.predictor.step(frame)
    outputs = dict(app._encode(pred, frame, (int(frame.stamp), 0)))
    table = codec.decode_predictions(outputs[app.pub_predictions]).table
    agents = typed.decode_predicted_agents(outputs[app.pub_objects]).table
    want = pred.table if k is None else top_modes(pred.table, STEPS, k)
    assert np.array_equal(table['goal'], want['goal']) and np.array_equal(table['id'], want['id'])
    assert np.array_equal(agents['goal'], want['goal']) and np.array_equal(agents['x'], want['x'])
    per_agent = np.unique(want.reshape(-1, STEPS)[:, 0]['id'], return_counts=True)[1]
    assert per_agent.max() == (k if k is not None else per_agent.max()) and (k is None or per_agent.max() <= k)


@pytest.mark.ros
def test_node_rejects_an_unknown_publish_modes(node_factory):
    _, node_mod = node_factory
    params = {name: spec[0] for name, spec in node_mod.NODE_PARAM_SPECS.items()}
    with pytest.raises(node_mod.StartupError, match='publish_modes'):
        node_mod.check_node_params(dict(params, publish_modes='best'))


@pytest.mark.ros
def test_each_frame_encodes_only_the_outputs_someone_reads(node_factory, scene):
    """process() encodes (and publishes) only the enabled outputs with a subscriber: nobody reads -> nothing
    encoded; a subscriber on ~/output/objects -> that one alone; warm_io and the tests encode every one."""
    import time

    import rclpy
    from flash_msgs.msg import PredictedAgents

    make, _ = node_factory
    app = make()
    frames = list(bagio.read_frames(ROOT / 'bags' / 'i80_real_scene'))[:3]
    for f in frames[:-1]:
        app.predictor.step(f)
    frame = Frame(frames[-1].stamp, frames[-1].objects, frames[-1].frame_id)
    pred = app.predictor.step(frame)
    stamp = (int(frame.stamp), 0)
    assert app._encode(pred, frame, stamp, subscribed_only=True) == []
    assert [pub for pub, _ in app._encode(pred, frame, stamp)] == [app.pub_objects, app.pub_predictions]
    reader = rclpy.create_node('modes_reader', context=app.node.context)
    try:
        reader.create_subscription(PredictedAgents, app.pub_objects.topic_name, lambda _: None, 10, raw=True)
        end = time.monotonic() + 10
        while app.pub_objects.get_subscription_count() == 0 and time.monotonic() < end:
            time.sleep(0.01)
        outputs = app._encode(pred, frame, stamp, subscribed_only=True)
        assert [pub for pub, _ in outputs] == [app.pub_objects]
        assert outputs[0][1] == dict(app._encode(pred, frame, stamp))[app.pub_objects]
    finally:
        reader.destroy_node()
