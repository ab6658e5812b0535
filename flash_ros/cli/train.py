"""`train`: build motion-profile samples from NGSIM files and train the 20 experts and the baselines.

    python -m flash_ros.cli.train --replica data/replica \\
        --us101 ../shared/ngsim/us101/us101_subset_0750am-0805am.csv.gz --out flash_ros/models

Its defaults are the shipped experts' settings, chosen on validation (docs/profiles.md, "Choices on
validation"), so this command makes them again (`make models`, then `calibrate`).

Samples are cached per file in `--cache` (data/profiles), so a second run only trains.
Sources: every `trajectories-*.txt.gz` (or `sample-*.txt.gz`) in `--replica` (simulated,
whole scenes) and the real US-101 subset (`--us101`: its follow-lane samples, each vehicle with
its leader reconstructed from Space_Headway, as `ngsim_to_bag --leaders-from-headway` writes it).
Training uses the protocol's train split, the validation NLL in each card its val split; the test
split is left to `eval_profiles`. `--search N` is the paper's randomised hyper-parameter search: N
trials (trial 0 = the given settings), each drawing learning rate, batch size, epochs, hidden layers
and mixture components; each expert keeps its best trial on the validation split (the NLL of its
mixture), its card records every candidate (`search`); the summary reports the trials' settings, the
chosen trial per expert, the seeds and the time spent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from flash_ros.cli import given
from flash_ros.learning.samples import (
    CHANGES_PREFIX,
    Samples,
    add_source_arguments,
    is_smoothed_copy,
    sources_of_args,
)
from flash_ros.profiles.experts import MAX_COMPONENTS, MAX_DEPTH
from flash_ros.profiles.layout import EXPERTS, N_EXPERTS

#: Repeats of the real US-101 training samples. They are 1.5 % of the follow-lane samples (7,917 of 519,344) and
#: the only real traffic; the simulated drivers' speed profiles do not transfer to it (docs/profiles.md).
REAL_WEIGHT = 100
#: Centred smoothing windows [frames] that `--smooth-frames` was tried with (the extra copies of the real subset:
#: the two smoothings real recordings here carry at the source, the I-80 scene's 7-frame average and the ego
#: scenes' ~+-1 s); validation rejected them, so the default is none (docs/profiles.md).
SMOOTH_FRAMES = (7, 21)
#: Repeats of the real US-101 subset's change-lane training samples (x 30: chosen on validation).
REAL_CHANGES = 30


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog='train', description=__doc__.split('\n')[0])
    add_source_arguments(p)
    p.add_argument('--out', type=Path, required=True, help='model folder to write')
    p.add_argument('--rebuild', action='store_true', help='rebuild cached samples')
    p.add_argument('--target', choices=('residual', 'distance'), default='residual',
                   help='what the networks learn: the residual over constant velocity (default) or the distances '
                   "themselves (the paper's target; an ablation, docs/profiles.md)")
    p.add_argument('--follow-batch', type=int, default=1024)
    p.add_argument('--follow-epochs', type=int, default=10)
    p.add_argument('--change-batch', type=int, default=32)
    p.add_argument('--change-epochs', type=int, default=20)
    p.add_argument('--lr', type=float, default=1e-3)
    p.add_argument('--hidden', type=int, nargs='+', default=None, metavar='UNITS',
                   help='widths of the 1-3 hidden layers of every expert (default 64 32, the shipped experts)')
    p.add_argument('--components', type=int, default=1, metavar='M',
                   help="mixture components of every expert's MDN head, 1-3 (default 1: the paper's single Gaussian)")
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--jobs', type=int, default=2, help='parallel training processes')
    p.add_argument('--without-side', action='store_true',
                   help="ablation: zero the side agents' left/right input (layout.SIDE_FIELDS 'left') in training "
                        'and its first-layer weights in the saved experts, as if they did not have it')
    p.add_argument('--search', type=int, default=0, metavar='N',
                   help='randomised hyper-parameter search: N trials (trial 0 = the settings above, the others drawn '
                        'from the search space of learning.training), each expert takes its best trial on the '
                        'validation split (default 0: no search)')
    p.add_argument('--search-seed', type=int, default=None, help='seed of the search draws (default 0)')
    p.add_argument('--search-budget', type=float, default=None, metavar='SECONDS',
                   help='no new trial once this much training time is spent or the next one would pass it at the '
                        "last trial's pace (default 3600)")
    p.add_argument('--real-weight', type=int, default=None,
                   help=f'repeat the real US-101 training samples this many times (default {REAL_WEIGHT}: chosen on '
                        'the real validation vehicles, docs/profiles.md)')
    p.add_argument('--smooth-frames', type=int, nargs='*', default=None, metavar='K',
                   help='add the real subset once more per centred smoothing window of K frames (odd), weighted as '
                        'the real samples, for the context-free expert (default: none, the shipped experts; tried: '
                        f'{" ".join(map(str, SMOOTH_FRAMES))})')
    p.add_argument('--speed-level', action='store_true',
                   help='ablation: the context-free expert reads the speed level too (by default it reads the speed '
                        'gains only, docs/profiles.md "Decisions")')
    p.add_argument('--change-without-speed-level', action='store_true',
                   help='the change-lane experts read the speed gains but not the speed level (by default they read '
                        'it; docs/profiles.md "Choices on validation")')
    p.add_argument('--real-changes', type=int, default=None, metavar='W',
                   help="the real US-101 subset's change-lane samples too, repeated W times (default "
                        f"{REAL_CHANGES}: chosen on validation; 0: none; their side agents are the subset's vehicles "
                        'only, the partial file misses the others)')
    p.add_argument('--keep-stream-mean', action='store_true',
                   help="ablation: the context-free expert learns each recording's mean residual too (by default "
                        'it is removed, docs/profiles.md "Decisions")')
    p.add_argument('--stream-trend', action=argparse.BooleanOptionalAction, default=True,
                   help='the context-free expert reads the stream trend (the mean 2-s speed gain of the vehicles in '
                        'view and whether there are any, layout.TREND_FIELDS) and learns from every sample once more '
                        'as if no one were in view (default on: chosen on validation, docs/profiles.md)')
    args = p.parse_args(argv)
    if args.hidden is not None and not (1 <= len(args.hidden) <= MAX_DEPTH and min(args.hidden) > 0):
        p.error(f'--hidden {" ".join(map(str, args.hidden))}: give 1 to {MAX_DEPTH} positive widths')
    if not 1 <= args.components <= MAX_COMPONENTS:
        p.error(f'--components {args.components}: supported 1 to {MAX_COMPONENTS}')
    refuse_clashes(p, args)
    defaults = {'search_seed': 0, 'search_budget': 3600.0, 'real_weight': REAL_WEIGHT,
                'smooth_frames': [], 'real_changes': REAL_CHANGES}
    for name, value in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    return args


def refuse_clashes(p: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """argparse error (exit 2) for an option the other options would make `train` ignore."""
    if not args.search and (named := given(args, '--search-seed', '--search-budget')):
        p.error(f'{named}: steer the hyper-parameter search, which only --search N (N > 0) runs')
    if args.real_changes is not None and args.real_changes < 0:
        p.error(f'--real-changes {args.real_changes}: give a repeat count >= 0')
    if args.speed_level and args.change_without_speed_level:
        p.error('--speed-level --change-without-speed-level: the first has every expert read the speed level')
    if args.us101 is None and (named := given(args, '--real-weight', '--smooth-frames', '--real-changes')):
        p.error(f'{named}: weight and smooth the real US-101 samples, which only --us101 CSV reads')


@dataclass
class TrainingData:
    """What `train` trains the experts on: the training split (real samples repeated `--real-weight` times) and the
    validation split of every source, each recording's stream mean (`means`, empty with `--keep-stream-mean`) as the
    (n, 5) offsets of the context-free expert's distances, and which samples are smoothed copies (the context-free
    expert's only)."""

    train: Samples
    val: Samples
    means: dict
    offset: np.ndarray
    offset_v: np.ndarray
    smoothed: np.ndarray
    smoothed_v: np.ndarray


def training_data(args: argparse.Namespace, sources: dict[str, Samples]) -> TrainingData:
    """`TrainingData` of `parse_args` options and the samples of `sources_of_args` (also for benchmarks that train one
    expert as `train` would, benchmarks/select_stream_trend.py)."""
    from flash_ros.learning.training import stream_means, stream_offset

    train = Samples.concat([s.of_split('train') for s in sources.values()])
    val = Samples.concat([s.of_split('val') for s in sources.values()])
    # each recording's mean residual, from its training split, removed for the context-free expert
    means = {} if args.keep_stream_mean else stream_means(train.source, train.inputs.x, train.dist, train.inputs.change)
    if args.without_side:
        from flash_ros.profiles.layout import MAX_SIDE, N_SIDE, SIDE_FIELDS, SIDE_START
        left = [SIDE_START + j * N_SIDE + SIDE_FIELDS.index('left') for j in range(MAX_SIDE)]
        train.inputs.x[:, left] = 0.0
        val.inputs.x[:, left] = 0.0
    # the experts see the real samples `real_weight` times (see --real-weight), the real change-lane samples
    # `real_changes` times
    real = [k for k in sources if k.startswith('real')]
    if args.real_weight > 1 and real:
        extra = [sources[k].of_split('train') for k in real] * (args.real_weight - 1)
        train = Samples.concat([train] + extra)
    changes = [k for k in sources if k.startswith(CHANGES_PREFIX)]
    if changes and args.real_changes != 1:
        train = Samples.concat([train.take(~np.isin(train.source, changes))]
                               + [sources[k].of_split('train') for k in changes] * args.real_changes)
    # the smoothed copies teach the context-free expert, whose inputs are the vehicle's own motion, to read it on
    # smooth positions; the experts with a vehicle in view keep the real share chosen on validation
    copies = [k for k in sources if is_smoothed_copy(k)]
    return TrainingData(train, val, means, stream_offset(train.source, means), stream_offset(val.source, means),
                        np.isin(train.source, copies), np.isin(val.source, copies))


def family_settings(args: argparse.Namespace):
    """The (follow-lane, change-lane) `TrainSettings` of `parse_args` options."""
    from flash_ros.learning.training import HIDDEN, TrainSettings

    over_cv = args.target == 'residual'
    level = True if args.speed_level else None
    arch = {'hidden': tuple(args.hidden or HIDDEN), 'components': args.components}
    follow = TrainSettings(args.follow_batch, args.follow_epochs, args.lr, args.seed, over_cv, level,
                           stream_trend=args.stream_trend, **arch)
    change = TrainSettings(args.change_batch, args.change_epochs, args.lr, args.seed, over_cv,
                           False if args.change_without_speed_level else level, stream_trend=args.stream_trend, **arch)
    return follow, change


def trial_scores(experts) -> dict:
    """A search trial's validation figures: the NLL and the per-horizon RMSE [m] of its experts' validation rows,
    pooled over the experts (weighted by their rows; copies of a smaller expert left out)."""
    own = [e for e in experts if 'fallback_of' not in e.card and e.card.get('val_samples')]
    n = np.array([e.card['val_samples'] for e in own], float)
    nll = np.array([e.card['val_nll'] for e in own])
    mse = np.array([np.square(e.card['val_rmse']) for e in own])
    return {'val_samples': int(n.sum()), 'val_nll': round(float(n @ nll / n.sum()), 4),
            'val_rmse': [round(float(v), 4) for v in np.sqrt(n @ mse / n.sum())]}


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.replica is None and args.us101 is None:
        print('train: give --replica and/or --us101', file=sys.stderr)
        return 2
    from dataclasses import replace

    from flash_ros.learning.training import (
        fit_baselines,
        sample_settings,
        select_per_expert,
        train_collection,
    )
    from flash_ros.profiles.experts import ProfileModel

    t0 = time.perf_counter()
    sources = sources_of_args(args, rebuild=args.rebuild)
    t_data = time.perf_counter() - t0
    data = training_data(args, sources)
    train, val, means = data.train, data.val, data.means
    offset, offset_v, smoothed, smoothed_v = data.offset, data.offset_v, data.smoothed, data.smoothed_v
    # the baselines' error variances are fitted on the recordings' training split as it is (not on the smoothed
    # copies)
    recorded = sorted(k for k in sources if not is_smoothed_copy(k))
    rec = Samples.concat([sources[k].of_split('train') for k in recorded])
    baselines = fit_baselines(rec.inputs.speed, rec.inputs.accel, rec.dist, {'data': recorded, 'split': 'train'})
    print(f'train: {len(train)} training samples ({int(train.inputs.change.sum())} change-lane), '
          f'{len(val)} validation; data {t_data:.1f} s', file=sys.stderr)
    follow, change = family_settings(args)
    t1 = time.perf_counter()
    ti, vi = train.inputs, val.inputs
    trials = []
    rng = np.random.default_rng(args.search_seed)
    for k in range(max(args.search, 1)):
        spent = time.perf_counter() - t1
        if k and (spent >= args.search_budget or spent + trials[-1]['seconds'] > args.search_budget):
            print(f'train: search budget {args.search_budget:.0f} s reached after {k} trials', file=sys.stderr)
            break
        if k:  # the draw: lr, batch, epochs, architecture; what the networks learn and read stays as given
            follow, change = (replace(drawn, residual=asked.residual, speed_level=asked.speed_level,
                                      stream_trend=asked.stream_trend)
                              for drawn, asked in zip(sample_settings(rng, args.seed), family_settings(args),
                                                      strict=True))
        t_k = time.perf_counter()
        with tqdm(total=N_EXPERTS, desc=f'experts (trial {k})' if args.search else 'experts', unit='expert',
                  file=sys.stderr) as bar:
            experts = train_collection(ti.x, train.dist, ti.change, ti.n_front, ti.n_side,
                                       vi.x, val.dist, vi.change, vi.n_front, vi.n_side,
                                       follow, change, jobs=args.jobs, progress=bar, offset=offset,
                                       offset_v=offset_v, context_free_only=smoothed, context_free_only_v=smoothed_v)
        trials.append({'trial': k, 'seed': args.seed, 'follow': follow, 'change': change, 'experts': experts,
                       'seconds': time.perf_counter() - t_k})
    if args.search:
        experts = select_per_expert(trials)
    t_train = time.perf_counter() - t1
    per_source = {k: {'samples': int(len(s.of_split('train'))),
                      'change_samples': int(s.of_split('train').inputs.change.sum())} for k, s in sources.items()}
    sample_epochs = 0
    for e in experts:
        e.card['data'] = {'sources': per_source, 'split': 'train (protocol split_of by vehicle id, per file)',
                          'follow_stride': args.follow_stride, 'change_stride': args.change_stride,
                          'real_weight': args.real_weight, 'smooth_frames': list(args.smooth_frames),
                          'real_changes': args.real_changes}
        if EXPERTS[e.index].context_free:
            e.card['stream_mean_removed'] = {k: [round(float(v), 4) for v in mu] for k, mu in means.items()}
            if args.stream_trend:
                e.card['no_one_in_view_copies'] = ('every training and validation sample twice: as recorded and with '
                                                   'the stream-trend block 0 (learning.training.expert_rows)')
        if 'fallback_of' not in e.card:
            sample_epochs += e.card['train_samples'] * e.card['epochs']
        if args.search:
            e.card['search'].update({'search_seed': args.search_seed, 'budget_seconds': args.search_budget,
                                     'training_seconds_all_trials': round(t_train, 1)})
    if args.without_side:
        from flash_ros.learning.training import without_side_input
        experts = without_side_input(experts)
    model = ProfileModel(experts, baselines, str(args.out))
    model.save(args.out)
    summary = {'train_seconds': round(t_train, 1), 'data_seconds': round(t_data, 1),
               'sample_epochs': sample_epochs,
               'sample_epochs_per_second': None if args.search else round(sample_epochs / t_train, 1),
               'jobs': args.jobs, 'experts': {EXPERTS[e.index].name: e.card.get('val_nll') for e in experts}}
    if args.search:
        summary['search'] = {'trials': [{'trial': t['trial'], 'seconds': round(t['seconds'], 1),
                                         'follow': vars(t['follow']), 'change': vars(t['change']),
                                         **trial_scores(t['experts'])} for t in trials],
                             'search_seed': args.search_seed, 'budget_seconds': args.search_budget,
                             'chosen': {EXPERTS[e.index].name: e.card['search']['chosen_trial'] for e in experts}}
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == '__main__':
    np.seterr(all='ignore')
    sys.exit(main())
