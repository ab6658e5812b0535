"""Every trained or tuned setting of Flash, chosen on validation data alone.

    .venv/bin/python benchmarks/select_on_validation.py [--stages start weight decisions trend changes search calibrate]
        [--out out/selection] [--redo] [--search-trials 20]

Validation data: the validation vehicles (protocol split `val`) of the real US-101 subset, and the
validation split of the six simulated replica files. No test split, no real I-80 scene and no ego
scene is read here: they are scored once, afterwards, by `benchmarks/eval_real.py`.

Stages, in this order (each one takes the choices of the stages before it); each writes
<out>/<stage>.json and is reused from there unless --redo:

1. `start`: the causal start-state estimators: `data.kinematics.YAW_FRAMES` (scored by CV's RMSE,
   which reads nothing but the converter's velocity) and `motion.history.ACCEL_SPAN` (by DA's RMSE,
   which reads nothing but that acceleration); US-101 val vehicles, each alone, stride 10.
2. `weight`: `train --real-weight`: the context-free expert trained alone per weight (shipped
   settings), scored on the US-101 val vehicles (alone) and the replica's 0-front val samples.
3. `decisions`: the three decisions of the context-free expert (docs/profiles.md): all three, each
   undone alone, and the undoings that helped together; the context-free expert trained alone as
   `train` trains it (the other 19 experts do not depend on them), scored at the expert level.
4. `trend`: the stream-trend input (`train --stream-trend`), with and without decision 2.
5. `changes`: what the change-lane experts learn from and read: the speed level or not
   (`train --change-without-speed-level`), the real subset's change-lane samples or not
   (`--real-changes W`); the change experts trained alone as `train` trains them, scored on the real
   US-101 val vehicles' change-lane samples (with their reconstructed leaders, as the bags replay them).
6. `search`: `train --search N` with the data settings chosen above: each expert takes its trial
   by validation NLL; the table (`--report`) lists every trial's settings, validation NLL and RMSE.
   Then the searched collection against that of the given settings alone, by J on every US-101
   val sample with its reconstructed leader (follow and change lane, routed to their experts).
7. `calibrate`: the per-horizon covariance scale of the chosen model on the US-101 val vehicles.

Objective of stages 2-4 (5: on the change-lane samples): J = the mean over 1-5 s of RMSE / CV's RMSE
(distance along the path, same samples) on the real US-101 val vehicles, each alone: the only real
traffic with a validation split. The replica's figure is printed beside it; a choice within 0.002 of
the best J goes to the setting with fewer departures from the plain training.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'benchmarks'))

from select_stream_trend import SELECTION_BASE  # noqa: E402  (benchmarks/)

from flash_ros.data import kinematics  # noqa: E402
from flash_ros.learning.samples import Samples, load_sources, sources_of_args  # noqa: E402
from flash_ros.motion import history  # noqa: E402
from flash_ros.profiles.layout import HORIZONS  # noqa: E402

US101 = ROOT.parent / 'shared' / 'ngsim' / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
REPLICA = ROOT / 'data' / 'replica'
CACHE = ROOT / 'data' / 'profiles'
STAGES = ('start', 'weight', 'decisions', 'trend', 'changes', 'search', 'calibrate')
#: Ties: a J within this of the best goes to the setting with fewer departures.
TIE = 0.002
YAW_FRAMES = (3, 5, 10, 15, 20)
#: 2.0 s is the longest span the history holds (motion.history.HISTORY_LEN).
ACCEL_SPANS = (0.5, 1.0, 1.5, 2.0)
REAL_WEIGHTS = (1, 3, 10, 30, 100, 300)
#: The three decisions, as train options that undo them (docs/profiles.md, "Decisions").
DECISIONS = {'speed_level': '--speed-level', 'stream_mean': '--keep-stream-mean', 'raw_only': '--smooth-frames'}
#: Repeats of the real change-lane samples tried by stage 5 (1,330 training samples, 16,331 of the replica).
REAL_CHANGES = (10, 30, 100)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- validation sets

def us101_val_alone() -> Samples:
    """Follow-lane samples of the real US-101 subset's validation vehicles, each built with no other vehicle."""
    from select_stream_trend import alone_val
    return alone_val(US101)


def _replica_val() -> Samples:
    """Every validation sample of the six replica files."""
    src = load_sources(REPLICA, None, CACHE, follow_stride=10, change_stride=5)
    return Samples.concat([x.of_split('val') for x in src.values()])


def _us101_leaders_val(*, changes: bool) -> Samples:
    """The real US-101 subset's validation samples with the reconstructed leaders: its follow-lane samples, or
    (`changes`) its change-lane samples."""
    from flash_ros.learning.samples import samples_of_file
    return samples_of_file(US101, leaders=True, follow_stride=10, change_stride=5, cache=CACHE, site='us101',
                           changes=changes).of_split('val')


def replica_val_0front() -> Samples:
    """The replica's validation follow-lane samples with no front agent (the context-free expert's)."""
    s = _replica_val()
    return s.take(~s.inputs.change & (s.inputs.n_front == 0))


def us101_val_changes() -> Samples:
    """Change-lane samples of the real US-101 subset's validation vehicles, with the reconstructed leaders."""
    return _us101_leaders_val(changes=True)


def us101_val_leaders() -> Samples:
    """Every sample of the real US-101 subset's validation vehicles with their reconstructed leaders (follow and
    change lane, each routed to its expert): what the whole collection is judged on."""
    return Samples.concat([_us101_leaders_val(changes=False), _us101_leaders_val(changes=True)])


def replica_val_changes() -> Samples:
    """The replica's validation change-lane samples."""
    s = _replica_val()
    return s.take(s.inputs.change)


def ratios(mean: np.ndarray, s: Samples) -> np.ndarray:
    """RMSE over CV's RMSE at 1..5 s on the samples."""
    cv = s.inputs.speed[:, None] * HORIZONS
    f, c = (np.sqrt(((m - s.dist) ** 2).mean(axis=0)) for m in (mean, cv))
    return f / c


def score_model(model_dir: Path, sets: dict[str, Samples]) -> dict[str, dict]:
    """Expert-level scores of a model folder (samples routed to their experts, as eval_profiles)."""
    from flash_ros.learning.scoring import mixture_nll
    from flash_ros.profiles.experts import ProfileModel
    model = ProfileModel.load(model_dir)
    out = {}
    for name, s in sets.items():
        mean, var, mix = model.density(s.inputs)  # a searched model's experts may be mixtures (M > 1)
        r = ratios(mean, s)
        out[name] = {'samples': len(s), 'ratio': [round(float(v), 4) for v in r], 'J': round(float(r.mean()), 4),
                     'mnll': round(float(mixture_nll(s.dist, mix).mean()), 4)}
    return out


def choose(rows: list[dict], key: str = 'J') -> dict:
    """The row of lowest `key`; within TIE of it, the one with the fewest departures (row['departures'])."""
    best = min(r[key] for r in rows)
    near = [r for r in rows if r[key] <= best + TIE]
    return min(near, key=lambda r: (r.get('departures', 0), r[key]))


def train(out: Path, flags: list[str], *, jobs: int = 2) -> dict:
    """One `train` run into out (reused when it holds a model); returns its summary."""
    summary = out / 'summary.json'
    if summary.is_file() and (out / 'expert_19.npz').is_file():
        return json.loads(summary.read_text())
    cmd = [sys.executable, '-m', 'flash_ros.cli.train', '--replica', str(REPLICA), '--us101', str(US101),
           '--out', str(out), '--jobs', str(jobs), *SELECTION_BASE, *flags]
    log('$ ' + ' '.join(cmd[1:]))
    t0 = time.perf_counter()
    res = subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    doc = json.loads(res.stdout)
    doc['wall_seconds'] = round(time.perf_counter() - t0, 1)
    summary.write_text(json.dumps(doc, indent=1))
    return doc


# --------------------------------------------------------------------------- stages

def stage_start(args, chosen: dict) -> dict:
    from flash_ros.evaluation import evaluator as E

    def rmse(method: str) -> list[float]:
        scenes = E.scenes_from_ngsim(US101, site='us101')
        ev = E.evaluate_scenes(scenes, methods=(method,), mode='protocol', split='val', stride=10, isolate=True,
                               jobs=args.jobs, progress=False)
        return [round(float(v), 4) for v in ev.report()['methods'][method]['rmse']]

    yaw0, span0 = kinematics.YAW_FRAMES, history.ACCEL_SPAN
    yaw_rows, span_rows = [], []
    try:
        for k in YAW_FRAMES:
            kinematics.YAW_FRAMES = k
            yaw_rows.append({'yaw_frames': k, 'cv_rmse': rmse('cv')})
            yaw_rows[-1]['J'] = round(float(np.mean(yaw_rows[-1]['cv_rmse'])), 4)
            log(f'YAW_FRAMES {k}: CV RMSE {yaw_rows[-1]["cv_rmse"]}')
        best_yaw = min(yaw_rows, key=lambda r: r['J'])['yaw_frames']
        kinematics.YAW_FRAMES = best_yaw
        for s in ACCEL_SPANS:
            history.ACCEL_SPAN = s
            span_rows.append({'accel_span': s, 'da_rmse': rmse('da')})
            span_rows[-1]['J'] = round(float(np.mean(span_rows[-1]['da_rmse'])), 4)
            log(f'ACCEL_SPAN {s}: DA RMSE {span_rows[-1]["da_rmse"]}')
    finally:
        kinematics.YAW_FRAMES, history.ACCEL_SPAN = yaw0, span0
    best_span = min(span_rows, key=lambda r: r['J'])['accel_span']
    return {'yaw_frames': yaw_rows, 'accel_span': span_rows,
            'chosen': {'YAW_FRAMES': best_yaw, 'ACCEL_SPAN': best_span},
            'in_code': {'YAW_FRAMES': yaw0, 'ACCEL_SPAN': span0}}


def stage_weight(args, chosen: dict) -> dict:
    import torch

    from flash_ros.learning.training import TrainSettings, fit_expert
    from flash_ros.profiles.experts import gaussian_nll
    torch.set_num_threads(1)
    src = load_sources(REPLICA, US101, CACHE, follow_stride=10, change_stride=5)
    real = [s for k, s in src.items() if k.startswith('real')]
    rep = [s for k, s in src.items() if k.startswith('replica')]

    def follow(parts, split):
        s = Samples.concat([x.of_split(split) for x in parts])
        return s.take(~s.inputs.change)

    r_train, p_train, p_val = follow(real, 'train'), follow(rep, 'train'), follow(rep, 'val')
    sets = {'US-101 val, alone': us101_val_alone(), 'replica val, 0 front': p_val.take(p_val.inputs.n_front == 0)}
    es_val = Samples.concat([p_val.take(np.arange(min(len(p_val), 20000))), follow(real, 'val')])
    rows = []
    for w in REAL_WEIGHTS:
        tr = Samples.concat([p_train] + [r_train] * w)
        e = fit_expert(0, tr.inputs.x, tr.dist, es_val.inputs.x, es_val.dist, TrainSettings(1024, 10))
        row = {'real_weight': w, 'departures': int(w != 1)}
        for name, s in sets.items():
            mu, var = e.predict(s.inputs.x)
            r = ratios(mu, s)
            row[name] = {'ratio': [round(float(v), 4) for v in r], 'mnll': round(float(gaussian_nll(s.dist, mu, var)
                                                                                        .mean()), 4)}
        row['J'] = round(float(np.mean(row['US-101 val, alone']['ratio'])), 4)
        log(f'real weight {w}: J {row["J"]}')
        rows.append(row)
    return {'rows': rows, 'chosen': {'real_weight': choose(rows)['real_weight']},
            'samples': {k: len(s) for k, s in sets.items()}}


_SETS: dict[str, Samples] = {}


def _sets() -> dict[str, Samples]:
    """The validation sets of stages 3-5 (built once)."""
    if not _SETS:
        _SETS.update({'US-101 val, alone': us101_val_alone(), 'replica val, 0 front': replica_val_0front()})
    return _SETS


def _context_free_variant(args, tag: str, flags: list[str]) -> Path:
    """A model folder: the shipped experts with the context-free expert trained alone as `train <flags>` would
    (select_stream_trend.train_context_free; the decisions and the trend input touch no other expert)."""
    from select_stream_trend import train_context_free

    from flash_ros.cli.train import SMOOTH_FRAMES
    from flash_ros.learning.samples import is_smoothed_copy
    from flash_ros.profiles.experts import ProfileModel
    del tag  # the folder is named by the flags: one training per distinct set of options
    folder = args.out / 'context_free' / ('_'.join(f.lstrip('-') for f in flags) or 'plain')
    if (folder / 'expert_19.npz').is_file() and not args.redo:
        return folder
    sources = load_sources(REPLICA, US101, CACHE, follow_stride=10, change_stride=5, smooth=SMOOTH_FRAMES)
    if '--smooth-frames' in flags:  # no smoothed copies
        sources = {k: v for k, v in sources.items() if not is_smoothed_copy(k)}
    t0 = time.perf_counter()
    e = train_context_free(flags, sources, REPLICA, US101)
    e.card['train_wall_seconds'] = round(time.perf_counter() - t0, 1)
    shipped = ProfileModel.load(ROOT / 'flash_ros' / 'models')
    ProfileModel([e, *shipped.experts[1:]], shipped.baselines, str(folder)).save(folder)
    return folder


def _variants(args, base: list[str], variants: dict[str, tuple[list[str], int]]) -> list[dict]:
    """Train and score each variant {tag: (flags, departures)} of the context-free expert."""
    from flash_ros.profiles.experts import ProfileModel
    sets = _sets()
    rows = []
    for tag, (flags, departures) in variants.items():
        folder = _context_free_variant(args, tag, base + flags)
        scores = score_model(folder, sets)
        card = ProfileModel.load(folder).experts[0].card
        rows.append({'variant': tag, 'flags': flags, 'departures': departures, **scores,
                     'J': scores['US-101 val, alone']['J'], 'val_nll': card.get('val_nll'),
                     'train_seconds': card.get('train_wall_seconds')})
        log(f'{tag}: J {rows[-1]["J"]}, replica 0-front J {scores["replica val, 0 front"]["J"]}')
    return rows


def stage_decisions(args, chosen: dict) -> dict:
    """All three decisions, then each undone alone; then every decision whose undoing lowered J undone together
    (one at a time, then their combination: 4-5 trainings instead of the 8 of the full grid)."""
    base = ['--real-weight', str(chosen['real_weight'])]
    variants = {'all_three': ([], 3)} | {f'undo_{n}': ([flag], 2) for n, flag in DECISIONS.items()}
    rows = _variants(args, base, variants)
    ref = rows[0]['J']
    hurting = [n for n, r in zip(DECISIONS, rows[1:], strict=True) if r['J'] < ref - TIE]
    if len(hurting) > 1:
        rows += _variants(args, base, {'+'.join(f'undo_{n}' for n in hurting): ([DECISIONS[n] for n in hurting],
                                                                            3 - len(hurting))})
    best = choose(rows)
    return {'rows': rows, 'chosen': {'flags': best['flags']}}


def stage_trend(args, chosen: dict) -> dict:
    base = ['--real-weight', str(chosen['real_weight']), *chosen['flags']]
    variants = {'without': ([], 0), 'stream_trend': (['--stream-trend'], 1)}
    if '--keep-stream-mean' not in chosen['flags']:
        variants['stream_trend+keep_stream_mean'] = (['--stream-trend', '--keep-stream-mean'], 2)
    rows = _variants(args, base, variants)
    best = choose(rows)
    return {'rows': rows, 'chosen': {'trend_flags': best['flags']}}


def _change_variant(args, flags: list[str]) -> Path:
    """A model folder: the shipped experts with the 16 change-lane experts trained alone as `train <flags>` trains
    them (what they learn does not depend on the follow-lane family)."""
    from flash_ros.cli import train as train_cli
    from flash_ros.learning.training import train_collection
    from flash_ros.profiles.experts import ProfileModel
    folder = args.out / 'changes' / ('_'.join(f.lstrip('-') for f in flags) or 'plain')
    if (folder / 'expert_19.npz').is_file() and not args.redo:
        return folder
    targs = train_cli.parse_args(['--replica', str(REPLICA), '--us101', str(US101), '--cache', str(CACHE),
                                  '--out', str(folder), *SELECTION_BASE, *flags])
    sources = sources_of_args(targs)  # the sources `train` reads with these options
    data = train_cli.training_data(targs, sources)
    follow, change = train_cli.family_settings(targs)
    ti, vi = data.train.inputs, data.val.inputs
    t0 = time.perf_counter()
    experts = train_collection(ti.x, data.train.dist, ti.change, ti.n_front, ti.n_side, vi.x, data.val.dist,
                               vi.change, vi.n_front, vi.n_side, follow, change, jobs=args.jobs, offset=data.offset,
                               offset_v=data.offset_v, context_free_only=data.smoothed,
                               context_free_only_v=data.smoothed_v, family='change')
    seconds = round(time.perf_counter() - t0, 1)
    for e in experts:
        e.card['trained_by'] = 'benchmarks/select_on_validation.py: the change-lane experts alone, as `train ' + \
            ' '.join(flags) + '`'
        e.card['family_train_wall_seconds'] = seconds
    shipped = ProfileModel.load(ROOT / 'flash_ros' / 'models')
    ProfileModel([*shipped.experts[:4], *experts], shipped.baselines, str(folder)).save(folder)
    return folder


_CHANGE_SETS: dict[str, Samples] = {}


def _change_sets() -> dict[str, Samples]:
    """The validation sets of stage 5 (built once)."""
    if not _CHANGE_SETS:
        _CHANGE_SETS.update({'US-101 val changes, leaders': us101_val_changes(),
                             'replica val changes': replica_val_changes()})
    return _CHANGE_SETS


def stage_changes(args, chosen: dict) -> dict:
    """The change-lane experts with and without the speed level, with and without the real change-lane samples."""
    from flash_ros.profiles.experts import ProfileModel
    base = ['--real-weight', str(chosen['real_weight']), *chosen['flags'], *chosen.get('trend_flags', [])]
    sets = _change_sets()
    variants = {'as_trained': ([], 0), 'without_speed_level': (['--change-without-speed-level'], 1)}
    for w in REAL_CHANGES:
        variants[f'real_changes_{w}'] = (['--real-changes', str(w)], 1)
        variants[f'real_changes_{w}+without_speed_level'] = (['--real-changes', str(w),
                                                              '--change-without-speed-level'], 2)
    rows = []
    for tag, (flags, departures) in variants.items():
        folder = _change_variant(args, base + flags)
        scores = score_model(folder, sets)
        cards = [e.card for e in ProfileModel.load(folder).experts[4:]]
        rows.append({'variant': tag, 'flags': flags, 'departures': departures, **scores,
                     'J': scores['US-101 val changes, leaders']['J'],
                     'train_seconds': cards[0].get('family_train_wall_seconds')})
        log(f'{tag}: J {rows[-1]["J"]}, replica changes J {scores["replica val changes"]["J"]}')
    best = choose(rows)
    return {'rows': rows, 'chosen': {'change_flags': best['flags']}, 'samples': {k: len(s) for k, s in sets.items()}}


def stage_search(args, chosen: dict) -> dict:
    """`train --search N` (each expert takes its trial by validation NLL), then the searched collection against
    the collection of the given settings alone (trial 0), by J on every US-101 val sample with its leader: the
    search optimises the likelihood, the tables score the mean."""
    data = ['--real-weight', str(chosen['real_weight']), *chosen['flags'], *chosen.get('trend_flags', []),
            *chosen.get('change_flags', [])]
    flags = [*data, '--search', str(args.search_trials), '--search-budget', str(args.search_budget)]
    sets = {'US-101 val, leaders': us101_val_leaders()} | _sets() | _change_sets()
    rows = []
    for tag, out, f, departures in (('search', args.out / 'search' / 'models', flags, 1),
                                    ('given settings', args.out / 'search' / 'given', data, 0)):
        summary = train(out, f, jobs=args.jobs)
        scores = score_model(out, sets)
        rows.append({'variant': tag, 'model_dir': str(out), 'train_flags': f, 'departures': departures,
                     'summary': summary, 'scores': scores, 'J': scores['US-101 val, leaders']['J']})
        log(f'{tag}: J {rows[-1]["J"]} ' + ', '.join(f'{k} {v["J"]}' for k, v in scores.items()))
    best = choose(rows)
    return {'rows': rows, 'summary': rows[0]['summary'], 'chosen': {'model_dir': best['model_dir'],
                                                                    'train_flags': best['train_flags']}}


def stage_calibrate(args, chosen: dict) -> dict:
    model = Path(chosen['model_dir'])
    cmd = [sys.executable, '-m', 'flash_ros.cli.calibrate', str(US101), '--model-dir', str(model)]
    log('$ ' + ' '.join(cmd[1:]))
    subprocess.run(cmd, check=True, cwd=ROOT)
    return {'calibration': json.loads((model / 'calibration.json').read_text()), 'chosen': {}}


def search_table(doc: dict) -> str:
    """Markdown: every trial of the search stage (settings per family, pooled validation NLL and RMSE, time) and
    how many experts chose it."""
    search = doc['summary']['search']
    chosen = list(search['chosen'].values())

    def arch(st: dict) -> str:
        return f'{"-".join(map(str, st["hidden"]))} M{st["components"]}, b{st["batch"]} e{st["epochs"]}'

    lines = ['| trial | lr | follow-lane | change-lane | val NLL | val RMSE 1 / 3 / 5 s [m] | s | chosen by |',
             '|---|---|---|---|---|---|---|---|']
    for t in search['trials']:
        r = t['val_rmse']
        lines.append(f'| {t["trial"]} | {t["follow"]["lr"]:.2g} | {arch(t["follow"])} | {arch(t["change"])} | '
                     f'{t["val_nll"]:.3f} | {r[0]:.2f} / {r[2]:.2f} / {r[4]:.2f} | {t["seconds"]:.0f} | '
                     f'{chosen.count(t["trial"])} |')
    return '\n'.join(lines)


RUN = {'start': stage_start, 'weight': stage_weight, 'decisions': stage_decisions, 'trend': stage_trend,
       'changes': stage_changes, 'search': stage_search, 'calibrate': stage_calibrate}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--stages', nargs='+', choices=STAGES, default=list(STAGES))
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'selection')
    p.add_argument('--redo', action='store_true', help='run the stages again although their JSON exists')
    p.add_argument('--search-trials', type=int, default=20)
    p.add_argument('--search-budget', type=float, default=5400.0, help='seconds (default 90 min)')
    p.add_argument('--jobs', type=int, default=2)
    p.add_argument('--report', action='store_true', help="print the search stage's table (Markdown) and exit")
    args = p.parse_args(argv)
    if args.report:
        print(search_table(json.loads((args.out / 'search.json').read_text())))
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    chosen: dict = {}
    for stage in STAGES:
        path = args.out / f'{stage}.json'
        if stage in args.stages and (args.redo or not path.is_file()):
            t0 = time.perf_counter()
            doc = RUN[stage](args, chosen)
            doc['seconds'] = round(time.perf_counter() - t0, 1)
            path.write_text(json.dumps(doc, indent=1))
            log(f'{stage}: {doc["chosen"]} ({doc["seconds"]:.0f} s)')
        elif path.is_file():
            doc = json.loads(path.read_text())
        else:
            continue
        chosen.update(doc['chosen'])
    print(json.dumps(chosen, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
