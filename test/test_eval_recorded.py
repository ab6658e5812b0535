"""Recorded predictions and `--run` on the same bag give the same numbers (issue 8).

Two recordings of the real I-80 scene (its first 6 s, every vehicle):
- the shared Predictor core stepped over the bag's frames, each output encoded through the
  codec into a predictions bag (the offline path of the node's wire format);
- the live, INSTALLED `predictor` node fed by `replay` and recorded by the demo's recorder
  (skipped only when install/ has no predictor, i.e. before `make build`).
Both are scored with `evaluate --predictions ... --mode stream` and compared with
`evaluate --run --mode stream`.
"""

import json

import numpy as np
import pytest

from flash_ros.cli import demo, evaluate
from flash_ros.cli.ngsim_to_bag import convert
from flash_ros.config import PredictorConfig
from flash_ros.predictor import Predictor
from flash_ros.ros import codec
from flash_ros.ros.bag import BagWriter, read_frames


@pytest.fixture(scope='module')
def scene_bag(shared_ngsim, tmp_path_factory):
    out = tmp_path_factory.mktemp('rec') / 'i80_6s'
    convert([shared_ngsim / 'i80' / 'i80_0400-0415_scene_200veh_10s.csv.gz'], out, site='i80', duration=6.0,
            data='real NGSIM', progress=False, log=lambda *_: None)
    return out


COMMON = ['--mode', 'stream', '--split', 'all', '--stride', '1', '--methods', 'flash']


@pytest.fixture(scope='module')
def run_doc(scene_bag, tmp_path_factory):
    """`evaluate --run` of the bag, once for both recordings."""
    return _run_json(tmp_path_factory.mktemp('run'), 'run', [str(scene_bag)] + COMMON + ['--run'])


def _run_json(tmp_path, name, args):
    out = tmp_path / f'{name}.json'
    assert evaluate.main(args + ['--json', str(out), '--quiet', '--jobs', '1']) == 0
    return json.loads(out.read_text())


def _same_numbers(a, b, method='flash'):
    assert a['windows'] == b['windows'] > 0
    for key in ('rmse', 'fde', 'min_ade', 'min_fde', 'nll', 'counts'):
        assert np.array_equal(np.array(a['methods'][method][key], float), np.array(b['methods'][method][key], float),
                              equal_nan=True), key


def test_codec_recorded_predictions_equal_run(scene_bag, run_doc, tmp_path):
    pred = Predictor(PredictorConfig(site='i80'))
    rec = tmp_path / 'pred'
    n = 0
    with BagWriter(rec) as bag:
        bag.add_topic('/predictor/output/predictions', codec.POINTCLOUD2)
        for frame in read_frames(scene_bag):
            out = pred.step(frame)
            bag.write('/predictor/output/predictions', codec.stamp_to_ns(out.stamp), codec.encode_predictions(out))
            n += 1
    assert n == 60
    run = run_doc
    recorded = _run_json(tmp_path, 'rec', [str(scene_bag)] + COMMON + ['--predictions', str(rec)])
    _same_numbers(run, recorded)
    assert recorded['settings']['recorded'] == 'flash' and run['settings']['recorded'] is None
    # the windows: 200 vehicles x frames 30..58 of the bag (frame 59 has no future)
    assert run['windows'] == 200 * 29


@pytest.mark.ros
def test_live_node_recording_equals_run(scene_bag, run_doc, tmp_path):
    if demo.installed('predictor') is None:
        pytest.skip('predictor not installed (make build)')
    pred_bag = demo.run_node_demo(scene_bag, 'i80', 60, tmp_path, rate=2.0)
    assert pred_bag is not None
    live = _run_json(tmp_path, 'live', [str(scene_bag)] + COMMON + ['--predictions', str(pred_bag)])
    _same_numbers(run_doc, live)
    assert live['windows'] == 200 * 29
