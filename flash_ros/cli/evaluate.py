"""`evaluate`: score Flash, CV and DA on NGSIM bags (or NGSIM files) with the benchmark protocol.

    evaluate BAG [BAG ...] [--predictions PRED_BAG | --run] [--mode {protocol,stream}]
             [--split {test,val,train,all}] [--stride N] [--json OUT] [--markdown OUT] [--plots DIR]

An input ending in .txt, .txt.gz, .csv or .csv.gz is read as an NGSIM file (`read_ngsim`),
anything else as a rosbag2 bag. See docs/evaluation.md.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from flash_ros.cli import given
from flash_ros.data import protocol as P
from flash_ros.evaluation import closeup
from flash_ros.evaluation.evaluator import (
    METHODS,
    TARGETS,
    EvaluationError,
    Scene,
    evaluate_scenes,
    is_ngsim_file,
    scene_from_bag,
    scenes_from_ngsim,
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog='evaluate', description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('inputs', nargs='+', help='bag(s) with /objects, or NGSIM file(s)')
    src = ap.add_mutually_exclusive_group()
    src.add_argument('--predictions', metavar='PRED_BAG', help='bag of recorded predictions of the first input '
                     '(scored as --recorded-method; the other methods are run offline)')
    src.add_argument('--run', action='store_true', help='run the Predictor core offline (the default)')
    ap.add_argument('--predictions-topic', default=None, help='topic of the recorded predictions '
                    '(default: the only prediction topic: a PointCloud2 other than /objects, or a '
                    'flash_msgs/PredictedAgents)')
    ap.add_argument('--recorded-method', default=None, choices=METHODS,
                    help='method the --predictions were made by (default flash)')
    ap.add_argument('--mode', choices=('protocol', 'stream'), default='protocol',
                    help='protocol: every window from an empty posterior 3 s before t; stream: continuous state')
    ap.add_argument('--split', choices=('test', 'val', 'train', 'all'), default='test')
    ap.add_argument('--stride', type=int, default=10, help='one prediction time every N frames (default 10 = 1 s)')
    ap.add_argument('--methods', default=','.join(METHODS), help='comma-separated subset of flash,cv,da')
    ap.add_argument('--full-horizon', action='store_true', help='keep only windows whose future reaches 5 s')
    ap.add_argument('--isolate', action='store_true', help='predict each vehicle alone (no neighbours)')
    ap.add_argument('--targets', choices=TARGETS, default='all',
                    help='score every vehicle (default) or only the ego vehicles of an ego scene (every vehicle is '
                    'still predicted, together)')
    ap.add_argument('--leaders-from-headway', action='store_true',
                    help="NGSIM files: add each vehicle's leader reconstructed from Space_Headway (context, never "
                    'scored), as ngsim_to_bag --leaders-from-headway')
    ap.add_argument('--site', choices=('us101', 'i80'), help='site of NGSIM-file inputs (default: from the name)')
    ap.add_argument('--config', help='predictor params file (default: the built-in defaults = config/predictor.yaml)')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='override a predictor parameter, e.g. --set inference.gamma=0.2')
    ap.add_argument('--jobs', type=int, default=2, help='worker processes (default 2)')
    ap.add_argument('--data', help='data label for the report (default: from metadata / file name)')
    ap.add_argument('--json', metavar='OUT', help='write the JSON report')
    ap.add_argument('--markdown', metavar='OUT', help='write the Markdown report')
    ap.add_argument('--plots', metavar='DIR', help='write eval_rmse.png, eval_runtime.png, eval_reliability.png, '
                    'eval_closeup.png (a lane changer), eval_agents.png (one agent of each kind), eval_posterior.png '
                    '(the lane change over time) and eval_agents.json')
    ap.add_argument('--accel-limit', type=float, default=None, metavar='M_S2',
                    help='feasibility check: |acceleration| limit [m/s^2] (default 8)')
    ap.add_argument('--jerk-limit', type=float, default=None, metavar='M_S3',
                    help='feasibility check: |jerk| limit [m/s^3] (default 10)')
    ap.add_argument('--title', default=None, help='title of the Markdown report and the plots (default Evaluation)')
    ap.add_argument('--quiet', action='store_true', help='no progress bar, no table')
    return ap


def refuse_clashes(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """argparse error (exit 2) for an option the other options would make `evaluate` ignore."""
    ngsim = [p for p in args.inputs if is_ngsim_file(p)]
    if args.isolate and args.leaders_from_headway:
        ap.error('--isolate predicts each vehicle alone, so the leaders that --leaders-from-headway adds would be '
                 'dropped: choose one')
    if args.leaders_from_headway and not ngsim:
        ap.error('--leaders-from-headway reconstructs leaders of NGSIM-file inputs and all inputs are bags (a bag '
                 'has them if ngsim_to_bag --leaders-from-headway wrote it)')
    if args.site and not ngsim:
        ap.error('--site names the site of NGSIM-file inputs and all inputs are bags (a bag stores its site)')
    if not args.predictions and (named := given(args, '--predictions-topic', '--recorded-method')):
        ap.error(f'{named}: only for recorded --predictions, and none are given')
    if args.predictions and args.isolate:
        ap.error('--isolate predicts the offline methods alone, but the recorded --predictions were made with '
                 'every neighbour: the figures would compare different runs')
    if args.title is not None and not (args.markdown or args.plots):
        ap.error('--title titles the Markdown report and the plots: give --markdown OUT or --plots DIR')


def _config(args):
    from flash_ros.config import PredictorConfig, from_flat, load_config
    overrides = {}
    for item in args.set:
        if '=' not in item:
            raise EvaluationError(f'--set {item!r}: expected NAME=VALUE')
        k, v = item.split('=', 1)
        overrides[k] = _parse_value(v)
    if args.config:
        return load_config(args.config, overrides)
    return from_flat(overrides, '--set') if overrides else PredictorConfig()


def _limits(args) -> tuple[float, float]:
    from flash_ros.evaluation.feasibility import ACCEL_LIMIT, JERK_LIMIT
    a = ACCEL_LIMIT if args.accel_limit is None else args.accel_limit
    j = JERK_LIMIT if args.jerk_limit is None else args.jerk_limit
    if not (a > 0 and j > 0):
        raise EvaluationError(f'--accel-limit and --jerk-limit must be > 0, got {a} and {j}')
    return a, j


def _parse_value(v: str):
    for cast in (int, float):
        try:
            return cast(v)
        except ValueError:
            pass
    return {'true': True, 'false': False}.get(v.lower(), v)


def load_scenes(args) -> list[Scene]:
    scenes = []
    for path in args.inputs:
        if is_ngsim_file(path):
            scenes += scenes_from_ngsim(path, site=args.site, data=args.data,
                                        leaders=getattr(args, 'leaders_from_headway', False))
        else:
            scenes.append(scene_from_bag(path, data=args.data))
    return scenes


def _prediction_topic(bag: str, topic: str | None) -> str:
    from flash_ros.ros.bag import OBJECTS_TOPIC, topics
    if topic:
        return topic
    have = topics(bag)
    cands = [t for t, (ty, _) in have.items()
             if (ty.endswith('PointCloud2') and t != OBJECTS_TOPIC) or ty == 'flash_msgs/msg/PredictedAgents']
    if len(cands) != 1:
        raise EvaluationError(f'{bag}: cannot tell the predictions topic (prediction topics: {sorted(cands)}); '
                              'pass --predictions-topic')
    return cands[0]


def write_plots(ev, doc: dict, out: Path, title: str, cfg) -> list[Path]:
    """The figures of `--plots`; the close-ups re-run the evaluated configuration on the picked agents."""
    from flash_ros.evaluation import plots
    written = [plots.plot_rmse(doc, out / 'eval_rmse.png', title), plots.plot_runtime(doc, out / 'eval_runtime.png'),
               plots.plot_reliability(doc, out / 'eval_reliability.png')]
    if 'flash' not in doc['methods']:
        return written
    views = agent_views(ev, cfg)
    if not views:
        print('evaluate: no agent of any close-up kind in the scored vehicles; no close-ups', file=sys.stderr)
        return written
    mode = doc['settings']['mode']
    alone = ', each vehicle alone' if ev.settings['isolate'] else ''
    data = ', '.join(doc['data'])
    main = next((v for v in views if v.pick.kind == 'lane changer'), views[0])
    written.append(plots.save_figure(plots.closeup_figure(
        [main], main.roadmap, f'{data}: {main.scene} at {main.stamp - main.start:.1f} s, Flash ({main.pick.kind}, '
        f'2 s before its lane crossing{alone})' if main.pick.cross >= 0 else f'{data}: {main.scene}{alone}'),
        out / 'eval_closeup.png'))
    written.append(plots.save_figure(plots.closeup_figure(
        views, main.roadmap, f'{data}{alone}: one agent of each kind as Flash saw it (state carried '
        f'{closeup.BEFORE / 10:.0f} s before each picture; the scores above are {mode} mode)'),
        out / 'eval_agents.png'))
    if main.pick.cross >= 0:
        written.append(plots.save_figure(plots.posterior_figure(
            main, f'{data}: vehicle {main.pick.vehicle} changes lane ({main.scene}{alone})'),
            out / 'eval_posterior.png'))
    summary = [{'scene': v.scene, 'vehicle': v.pick.vehicle, 'kind': v.pick.kind, 'frame_position': v.pick.pos,
                'crossing_position': v.pick.cross, 'stamp': v.stamp,
                'goals': [{'goal': g, 'type': plots.GOAL_NAMES.get(t, str(t)), 'posterior': p} for g, t, p in v.goals],
                'front': v.front, 'side': v.side} for v in views]
    (out / 'eval_agents.json').write_text(json.dumps(summary, indent=1) + '\n')
    written.append(out / 'eval_agents.json')
    return written


def agent_views(ev, cfg) -> list:
    """One AgentView per close-up kind, each from the first scene that has one (closeup.pick_agents)."""
    from flash_ros.map.roadmap import load_configured
    isolated = bool(ev.settings['isolate'])
    views, done, maps = [], set(), {}
    for scene, wins in zip(ev.scenes, ev.windows, strict=True):
        if len(wins) == 0:
            continue
        for pick in closeup.pick_agents(scene, np.unique(wins.vehicle), isolated=isolated):
            if pick.kind in done:
                continue
            if scene.site not in maps:
                maps[scene.site] = load_configured(cfg.map_path, scene.site, cfg.map_origin)
            view = closeup.agent_view(scene, pick, cfg, isolated=isolated, roadmap=maps[scene.site])
            view.scene, view.roadmap, view.start = scene.name, maps[scene.site], float(scene.frames[0].stamp)
            views.append(view)
            done.add(pick.kind)
        if len(done) == len(closeup.KINDS):
            break
    order = {k: i for i, k in enumerate(closeup.KINDS)}
    return sorted(views, key=lambda v: order[v.pick.kind])


def _code_version() -> str:
    """git commit of the evaluated code (+ '-dirty' with uncommitted changes), '' outside a checkout."""
    import subprocess
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(['git', '-C', str(root), 'rev-parse', '--short', 'HEAD'], capture_output=True,
                              text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(['git', '-C', str(root), 'status', '--porcelain', '--untracked-files=no', 'flash_ros'],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''
    return head + ('-dirty' if dirty and head else '')


def _input_errors() -> tuple[type[Exception], ...]:
    """Errors that mean a bad input or option (exit 2 with the message), not a bug."""
    from flash_ros.config import ConfigError
    from flash_ros.data.leaders import LeaderError
    from flash_ros.data.ngsim import NgsimError
    from flash_ros.ros.bag import BagError
    from flash_ros.ros.codec import CodecError
    return EvaluationError, P.ProtocolError, BagError, CodecError, ConfigError, NgsimError, LeaderError


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    refuse_clashes(ap, args)
    args.recorded_method = args.recorded_method or 'flash'
    args.title = args.title or 'Evaluation'
    try:
        methods = [m.strip() for m in args.methods.split(',') if m.strip()]
        bad = [m for m in methods if m not in METHODS]
        if bad or not methods:
            raise EvaluationError(f'--methods: unknown {bad} (choose from {", ".join(METHODS)})')
        cfg = _config(args)
        scenes = load_scenes(args)
        recorded = None
        if args.predictions:
            from flash_ros.ros.bag import read_predictions
            mode = args.mode
            if mode != 'stream':
                raise EvaluationError('--predictions are a continuous recording: use --mode stream')
            if len(scenes) != 1:
                raise EvaluationError('--predictions needs exactly one input bag')
            recorded = {0: read_predictions(args.predictions, _prediction_topic(args.predictions,
                                                                                args.predictions_topic))}
        ev = evaluate_scenes(scenes, methods=methods, cfg=cfg, mode=args.mode, split=args.split, stride=args.stride,
                             isolate=args.isolate, full_horizon=args.full_horizon, targets=args.targets,
                             jobs=args.jobs, recorded=recorded,
                             recorded_method=args.recorded_method,
                             progress=not args.quiet,
                             limits=_limits(args))
    except _input_errors() as exc:
        print(f'evaluate: {exc}', file=sys.stderr)
        return 2
    doc = ev.report()
    command = 'evaluate ' + ' '.join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    doc['command'] = command
    doc['code'] = _code_version()
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=1, sort_keys=False) + '\n')
    if args.markdown:
        from flash_ros.evaluation.report import markdown
        Path(args.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(args.markdown).write_text(markdown(doc, args.title, command))
    if args.plots:
        write_plots(ev, doc, Path(args.plots), args.title, cfg)
    if not args.quiet:
        from flash_ros.evaluation.report import console
        print(console(doc))
    return 0


if __name__ == '__main__':
    sys.exit(main())
