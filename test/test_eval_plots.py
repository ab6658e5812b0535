"""The close-ups and the posterior-over-time picture, on real NGSIM (the bundled US-101 test vehicles with leaders).

They check what the pictures claim: the picked agents are of their kind in the truth, every goal is drawn with
its five 95 % ellipses and its posterior bar, the neighbours drawn are the ones `features.neighbours` chose, the
lane crossing is where the truth's lane changes; and that `evaluate --plots` writes them from a real bag.
"""

import json

import numpy as np
import pytest

from flash_ros.cli import demo, evaluate
from flash_ros.evaluation import closeup, plots
from flash_ros.evaluation import evaluator as E
from flash_ros.map.roadmap import RoadMap

BAG = demo.ROOT / 'bags' / 'us101_real_test_leaders'


@pytest.fixture(scope='module')
def scene():
    return E.scene_from_bag(BAG)


@pytest.fixture(scope='module')
def views(scene):
    picks = closeup.pick_agents(scene, np.unique(E.scene_windows(scene, 'all', 10).vehicle))
    roadmap = RoadMap.for_site('us101')
    out = [closeup.agent_view(scene, p, roadmap=roadmap) for p in picks]
    for v in out:
        v.roadmap = roadmap
    return out


def _lanes(scene, vehicle):
    return scene.rows['lane'][scene.rows['vehicle'] == vehicle]


def test_one_agent_of_each_kind_and_each_is_of_its_kind_in_the_truth(scene, views):
    assert [v.pick.kind for v in views] == list(closeup.KINDS)
    keeper, changer, follower = views
    assert np.unique(_lanes(scene, keeper.pick.vehicle)).size == 1
    lanes = _lanes(scene, changer.pick.vehicle)
    step = np.flatnonzero(lanes[1:] != lanes[:-1]) + 1
    assert step.size == 1 and abs(int(lanes[step[0]]) - int(lanes[step[0] - 1])) == 1
    rows = scene.rows[scene.rows['vehicle'] == changer.pick.vehicle]
    assert scene.frame_no[changer.pick.cross] == rows['frame'][step[0]]  # the crossing is the truth's lane change
    assert changer.pick.pos == changer.pick.cross - 20
    # the follower's leader, as the predictor's own neighbour selection saw it, is slower than the follower
    objs = follower.frame.objects
    speed = dict(zip(objs['id'].tolist(), np.hypot(objs['vx'], objs['vy']).tolist(), strict=True))
    assert follower.front, 'the follower has no front agent in the features'
    assert min(speed[i] for i in follower.front) < speed[follower.pick.vehicle] - closeup.SLOWER + 1e-6


def test_the_closeup_draws_every_goal_with_ellipses_bars_truth_and_the_chosen_neighbours(views):
    for v in views:
        fig = plots.closeup_figure([v], v.roadmap, 'test')
        ax, bx = fig.axes
        gids = [p.get_gid() or '' for p in ax.patches]
        assert sum(g.startswith('ellipse:') for g in gids) == 5 * len(v.goals)  # 95 % ellipses at 1..5 s
        assert sorted(int(g.split(':')[1]) for g in gids if g.startswith('ellipse:'))[::5] == sorted(
            g for g, _, _ in v.goals)
        assert gids.count('vehicle:agent') == 1
        assert gids.count('vehicle:front') + gids.count('vehicle:side') >= 1
        assert gids.count('vehicle:front') <= len(v.front) and gids.count('vehicle:side') <= len(v.side)
        assert [line.get_gid() for line in ax.lines].count('truth') == 1
        assert sum((line.get_gid() or '').startswith('goal:') for line in ax.lines) == len(v.goals)
        assert sum((line.get_gid() or '') == 'lane' for line in ax.lines) >= 3  # the road is drawn
        bars = [p for p in bx.patches if p.get_gid() == 'posterior'] or list(bx.patches)
        assert len(bars) == len(v.goals)
        assert np.allclose(sorted(b.get_width() for b in bars), sorted(p for _, _, p in v.goals))
        assert abs(sum(p for _, _, p in v.goals) - 1.0) < 1e-4
        plots.plt.close(fig)
    strip = plots.closeup_figure(views, views[0].roadmap, 'strip')
    assert len(strip.axes) == 2 * len(views)
    plots.plt.close(strip)


def test_the_posterior_over_time_spans_the_change_and_marks_the_crossing(views):
    changer = views[1]
    fig = plots.posterior_figure(changer)
    ax = fig.axes[0]
    crossing = [line for line in ax.lines if line.get_gid() == 'crossing']
    assert len(crossing) == 1 and np.allclose(crossing[0].get_xdata(), 0.0)
    types = [line for line in ax.lines if (line.get_gid() or '').startswith('type:')]
    assert len(types) >= 2
    t = types[0].get_xdata()
    assert t.min() <= -(closeup.BEFORE - 20) / 10 + 0.11 and t.max() >= closeup.AFTER / 10 - 0.11
    total = np.sum([line.get_ydata() for line in types], axis=0)
    assert np.all(total <= 1 + 1e-4) and np.all(total >= 0.98)  # the types drawn hold the whole posterior
    plots.plt.close(fig)


def test_evaluate_plots_writes_the_closeups_from_a_real_bag(tmp_path):
    t0, t1 = demo.densest(BAG, 30.0)
    bag = tmp_path / 'minute'
    assert demo.cut_bag(BAG, bag, t0, t1) == 300
    out = tmp_path / 'plots'
    assert evaluate.main([str(bag), '--run', '--mode', 'stream', '--split', 'all', '--methods', 'flash,cv',
                          '--jobs', '1', '--quiet', '--plots', str(out)]) == 0
    for name in ('eval_rmse.png', 'eval_closeup.png', 'eval_agents.png', 'eval_posterior.png'):
        assert (out / name).stat().st_size > 10_000, name
    agents = json.loads((out / 'eval_agents.json').read_text())
    assert [a['kind'] for a in agents] == list(closeup.KINDS)
    assert any(a['front'] for a in agents)
    alone = tmp_path / 'alone'
    assert evaluate.main([str(bag), '--run', '--mode', 'stream', '--split', 'all', '--methods', 'flash',
                          '--jobs', '1', '--quiet', '--isolate', '--plots', str(alone)]) == 0
    agents = json.loads((alone / 'eval_agents.json').read_text())
    assert 'behind a slower leader' not in [a['kind'] for a in agents]  # nobody leads an isolated vehicle
    assert all(not a['front'] and not a['side'] for a in agents)


def test_demo_cut_is_the_densest_window(tmp_path):
    t0, t1 = demo.densest(BAG, 10.0)
    assert (t1 - t0) == pytest.approx(9.9e9, abs=1e6)
    from flash_ros.ros.bag import read_frames, read_metadata
    bag = tmp_path / 'cut'
    assert demo.cut_bag(BAG, bag, t0, t1) == 100
    stamps = np.array([f.stamp for f in read_frames(bag)])
    assert stamps.size == 100 and stamps.min() * 1e9 >= t0 - 1e3 and stamps.max() * 1e9 <= t1 + 1e3
    meta = read_metadata(bag)
    assert meta['site'] == 'us101' and meta['segment']['first_ns'] == t0
