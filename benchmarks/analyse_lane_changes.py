"""Where Flash loses on real lane changes: the goal posterior, the lateral or the longitudinal profile.

    PYTHONPATH=. .venv/bin/python benchmarks/analyse_lane_changes.py [--sets us101_leaders us101_alone
        replica_us101 replica_i80] [--max-vehicles N] [--recognition-step S] [--max-events N]
        [--set NAME=VALUE ...] [--json OUT] [--markdown OUT] [--plot PNG]

VALIDATION data only (the protocol's `val` split; there is no option for another): the change-lane stratum
of `evaluate` (`behaviour_labels`), protocol mode, stride 10, scored by the evaluator itself
(`evaluate_scenes` with `select` = the change-lane windows and the `lanechange.Collector` tap). Sets:

- `us101_leaders`: the real US-101 subset, each vehicle with its leader reconstructed from Space_Headway
  (`evaluate --leaders-from-headway`);
- `us101_alone`: the same vehicles, each alone (`evaluate --isolate`);
- `replica_us101`, `replica_i80`: the simulated replica (`data/replica`, `make replica`), the three files
  of each site; `--max-vehicles N` keeps each file's first N validation vehicles (by id).

Per set: RMSE at 1-5 s of Flash's most likely trajectory, CV and DA; each split along / across the true
future path (`lanechange.path_components`); Flash's oracle goal (`lanechange.oracle_goal`) with its own
RMSE and split, hence the budget of Flash's mean squared error (posterior + lateral + longitudinal); and
the recognition of the true goal around the line crossing (`lanechange.recognition`, a protocol run per
event and time, on a grid of `--recognition-step` s from -4 to +3 s). `--plot` draws the mean posterior of
the true goal over time with its interquartile band (docs/img/lane_change_recognition.png).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.data import protocol as P  # noqa: E402
from flash_ros.evaluation import lanechange as L  # noqa: E402
from flash_ros.evaluation.evaluator import evaluate_scenes, scenes_from_ngsim  # noqa: E402
from flash_ros.frame import GoalType  # noqa: E402

US101 = ROOT.parent / 'shared' / 'ngsim' / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
REPLICA = ROOT / 'data' / 'replica'
REPLICA_FILES = {'us101': ('0750am-0805am', '0805am-0820am', '0820am-0835am'),
                 'i80': ('0400-0415', '0500-0515', '0515-0530')}
SETS = {
    'us101_leaders': ('real US-101 subset, val, each vehicle with its Space_Headway leader', 'real'),
    'us101_alone': ('real US-101 subset, val, each vehicle alone', 'real'),
    'replica_us101': ('simulated replica US-101 (3 files), val', 'replica'),
    'replica_i80': ('simulated replica I-80 (3 files), val', 'replica'),
}
METHODS = ('flash', 'cv', 'da')
SPLIT = 'val'  # never another: the figures tune nothing on the test split
STRIDE = 10


def _config(overrides: list[str]):
    from flash_ros.cli.evaluate import _parse_value
    from flash_ros.config import PredictorConfig, from_flat
    flat = {}
    for item in overrides:
        if '=' not in item:
            raise SystemExit(f'--set {item!r}: expected NAME=VALUE')
        k, v = item.split('=', 1)
        flat[k] = _parse_value(v)
    return from_flat(flat, '--set') if flat else PredictorConfig()


def load_set(name: str, *, max_vehicles: int | None):
    """(scenes, isolate, what was taken) of one set."""
    if name == 'us101_leaders':
        return scenes_from_ngsim(US101, leaders=True), False, 'every validation vehicle'
    if name == 'us101_alone':
        return scenes_from_ngsim(US101), True, 'every validation vehicle'
    site = name.split('_', 1)[1]
    paths = [REPLICA / f'trajectories-{f}.txt.gz' for f in REPLICA_FILES[site]]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise SystemExit(f'{name}: replica file(s) missing: {", ".join(missing)} (run `make replica`)')
    scenes = [s for p in paths for s in scenes_from_ngsim(p)]
    what = 'every validation vehicle' if max_vehicles is None else f'the first {max_vehicles} validation ' \
        'vehicles (by id) of each file'
    return scenes, False, what


def _select(max_vehicles: int | None, with_follow: bool):
    def select(scene, wins):
        keep = np.ones(len(wins), bool) if with_follow else wins.change.copy()
        if max_vehicles is not None:
            ids = np.unique(wins.vehicle)[:max_vehicles]  # val ids are consecutive: the first N of the split
            keep &= np.isin(wins.vehicle, ids)
        return keep
    return select


def _rmse(e: np.ndarray) -> list[float]:
    return [float(v) for v in P.aggregate(e, 'rmse')[0]]


def _mean(e: np.ndarray) -> list[float]:
    return [float(v) for v in P.aggregate(e)[0]]


def _split_errors(pred, true, valid, start, heading) -> dict:
    err = P.horizon_errors(np.where(np.isfinite(pred), pred, 0.0), true, valid & np.isfinite(pred).all(axis=-1))
    along, across = L.path_components(pred, true, valid, start, heading)
    return {'rmse': _rmse(err), 'along': _rmse(along), 'across': _rmse(across), 'along_bias': _mean(along),
            'err2': err ** 2, 'along2': along ** 2, 'across2': across ** 2, 'across_signed': across}


def analyse(name: str, *, cfg, max_vehicles: int | None, step: float, max_events: int | None,
            change_profile: str = 'expert', with_follow: bool = False) -> dict:
    t0 = time.perf_counter()
    model = None
    if change_profile != 'expert':
        from flash_ros.profiles.experts import ProfileModel
        model = L.RoutedModel(ProfileModel.load(cfg.model_dir or None), change=change_profile)
    scenes, isolate, what = load_set(name, max_vehicles=max_vehicles)
    t_load = time.perf_counter() - t0
    col = L.Collector()
    ev = evaluate_scenes(scenes, methods=METHODS, cfg=cfg, mode='protocol', split=SPLIT, stride=STRIDE,
                         isolate=isolate, jobs=1, progress=False, select=_select(max_vehicles, with_follow), tap=col,
                         model=model)
    t_eval = time.perf_counter() - t0 - t_load
    taken = col.taken(ev)
    common = ev.common()
    wins = ev.windows
    cat = {k: np.concatenate([getattr(w, k) for w in wins]) for k in ('true', 'valid', 'start', 'heading', 'row')}
    ctxs = [L.change_rows(s.rows, s.site) for s in scenes]
    crossed = np.concatenate([c.crossed[w.row] for c, w in zip(ctxs, wins, strict=True)])
    direction = np.concatenate([c.direction[w.row] for c, w in zip(ctxs, wins, strict=True)])
    tau = np.concatenate([c.tau(s.rows['frame'][w.row], w.row) for c, s, w in zip(ctxs, scenes, wins, strict=True)])
    true, valid, start, heading = cat['true'], cat['valid'], cat['start'], cat['heading']
    change = ev.change()
    mask = common & change

    def block(sel: np.ndarray) -> dict:
        out = {'windows': int(sel.sum()), 'methods': {}}
        for m in METHODS:
            s = _split_errors(taken.ml[m][sel], true[sel], valid[sel], start[sel], heading[sel])
            s['rmse_evaluator'] = _rmse(ev.scores[m].ml[sel])
            out['methods'][m] = {k: v for k, v in s.items() if not isinstance(v, np.ndarray)}
        has = sel & (taken.oracle_type >= 0)
        out['oracle_windows'] = int(has.sum())
        o = _split_errors(taken.oracle[has], true[has], valid[has], start[has], heading[has])
        f = _split_errors(taken.ml['flash'][has], true[has], valid[has], start[has], heading[has])
        c = _split_errors(taken.ml['cv'][has], true[has], valid[has], start[has], heading[has])
        lag = o['across_signed'] * direction[has][:, None]  # > 0: the oracle is ahead of the true lateral move
        mse = {k: [float(v) for v in np.nanmean(a, axis=0)] for k, a in
               (('flash', f['err2']), ('oracle', o['err2']), ('oracle_along', o['along2']),
                ('oracle_across', o['across2']), ('cv', c['err2']), ('cv_along', c['along2']),
                ('cv_across', c['across2']))} if has.any() else {}
        out['oracle'] = {'rmse': o['rmse'], 'along': o['along'], 'across': o['across'], 'along_bias': o['along_bias'],
                         'lateral_lead': _mean(lag), 'flash_rmse_same_windows': f['rmse'],
                         'cv_rmse_same_windows': c['rmse'], 'mse': mse,
                         'ml_is_oracle': float(taken.ml_is_oracle[has].mean()) if has.any() else float('nan'),
                         'p_oracle_mean': float(np.nanmean(taken.p_oracle[has])) if has.any() else float('nan')}
        kinds = {}
        for g in GoalType:
            k = int((taken.ml_type[sel] == int(g)).sum())
            if k:
                kinds[g.name] = k
        out['ml_goal_types'] = kinds
        return out

    doc = {'set': name, 'label': SETS[name][0], 'data': SETS[name][1], 'taken': what, 'split': SPLIT,
           'change_profile': change_profile,
           'stride': STRIDE, 'isolate': isolate, 'inputs': [s.name for s in scenes],
           'vehicles': int(np.unique(np.concatenate([w.vehicle + 10 ** 7 * i for i, w in enumerate(wins)])).size),
           'all': block(mask), 'before_crossing': block(mask & ~crossed), 'after_crossing': block(mask & crossed),
           'missing': {m: int((~s.found).sum()) for m, s in ev.scores.items()}}
    if with_follow:  # the other stratum and all windows, for the effect of an experiment beyond the changes
        for key, sel in (('follow_lane', common & ~change), ('all_windows', common)):
            doc[key] = {'windows': int(sel.sum()), 'rmse': {m: _rmse(ev.scores[m].ml[sel]) for m in METHODS}}
    # the posterior of the oracle goal at the scored windows, by time to the crossing (1-s bins)
    bins = np.arange(-4.5, 4.51, 1.0)
    idx = np.digitize(tau, bins) - 1
    doc['window_posterior'] = {'bin_centres': (bins[:-1] + 0.5).tolist(),
                               'mean': [float(np.nanmean(taken.p_oracle[mask & (idx == b)]))
                                        if (mask & (idx == b)).any() else None for b in range(bins.size - 1)]}
    t1 = time.perf_counter()
    if step > 0:
        taus = np.round(np.arange(-4.0, 3.0 + 1e-9, step), 6)
        curves, events, checks = [], [], []
        for i, (scene, w, ctx) in enumerate(zip(scenes, wins, ctxs, strict=True)):
            evs = L.events_of(scene, w.take(common[ev.scene_index() == i]), ctx)
            if max_events is not None:
                evs = evs[:max_events]
            cur = L.recognition(scene, evs, ctx, cfg, taus=taus, isolate=isolate, model=model)
            curves.append(cur)
            events += [(scene.name, e.vehicle, e.crossing) for e in evs]
            # the same number as the scored window where a grid time is a window's time
            base = int(np.flatnonzero(ev.scene_index() == i)[0]) if len(w) else 0
            key = {(e.vehicle, e.crossing): k for k, e in enumerate(evs)}
            for j in range(len(w)):
                r = w.row[j]
                k = key.get((int(w.vehicle[j]), int(ctx.crossing[r])))
                if k is None:
                    continue
                d = int(scene.rows['frame'][r]) - int(ctx.crossing[r])
                hit = np.flatnonzero(np.rint(taus / L.FRAME_DT).astype(int) == d)
                if hit.size and np.isfinite(cur[k, hit[0]]) and np.isfinite(taken.p_oracle[base + j]):
                    checks.append(abs(cur[k, hit[0]] - taken.p_oracle[base + j]))
        cur = np.concatenate(curves) if curves else np.zeros((0, taus.size))
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)  # a grid time no event reaches: NaN
            mean = np.nanmean(cur, axis=0)
            q25, q50, q75 = np.nanpercentile(cur, [25, 50, 75], axis=0)
        firsts = np.array([L.first_above(taus, c) for c in cur])
        doc['recognition'] = {
            'events': len(events), 'taus': taus.tolist(), 'mean': _nan_none(mean), 'q25': _nan_none(q25),
            'median': _nan_none(q50), 'q75': _nan_none(q75), 'count': np.isfinite(cur).sum(axis=0).tolist(),
            'mean_first_above_half': _nan_none(L.first_above(taus, mean)),
            'event_first_above_half_median': _nan_none(float(np.nanmedian(firsts)) if np.isfinite(firsts).any()
                                                       else float('nan')),
            'events_never_above_half': int((~np.isfinite(firsts)).sum()),
            'check_vs_scored_windows': {'compared': len(checks),
                                        'max_abs_diff': float(max(checks)) if checks else None},
            'step': step}
    doc['seconds'] = {'load': round(t_load, 1), 'evaluate': round(t_eval, 1),
                      'recognition': round(time.perf_counter() - t1, 1)}
    return doc


def _nan_none(x):
    """JSON-safe copy: NaN and inf as None, numpy scalars and arrays as Python numbers and lists."""
    if isinstance(x, dict):
        return {k: _nan_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, np.ndarray)):
        return [_nan_none(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    return x


def _f(v, d=2) -> str:
    return '-' if v is None or not np.isfinite(v) else f'{v:.{d}f}'


def markdown(docs: list[dict], overrides: list[str], change_profile: str = 'expert') -> str:
    lines = [f'Config overrides: {" ".join(overrides) or "none (the shipped defaults)"}; change-family profile: '
             f'{change_profile}; split val, stride 10, protocol mode.', '',
             '| set | windows (before / after the crossing) | vehicles | method | 1 s | 2 s | 3 s | 4 s | 5 s | '
             'along @5 s | across @5 s |', '|---|---|---|---|---|---|---|---|---|---|---|']
    for d in docs:
        a = d['all']
        for i, m in enumerate(METHODS):
            s = a['methods'][m]
            head = f'{d["set"]} | {a["windows"]} ({d["before_crossing"]["windows"]} / ' \
                   f'{d["after_crossing"]["windows"]}) | {d["vehicles"]}' if i == 0 else ' | | '
            lines.append(f'| {head} | {m} | ' + ' | '.join(_f(v) for v in s['rmse']) +
                         f' | {_f(s["along"][-1])} | {_f(s["across"][-1])} |')
        o = a['oracle']
        lines.append(f'| | {a["oracle_windows"]} with an oracle | | oracle goal | ' +
                     ' | '.join(_f(v) for v in o['rmse']) + f' | {_f(o["along"][-1])} | {_f(o["across"][-1])} |')
    lines += ['', 'Budget of Flash\'s mean squared error at 5 s over the windows with an oracle [m^2]: '
              'posterior = MSE(most likely) - MSE(oracle); lateral = across(oracle)^2; longitudinal = '
              'along(oracle)^2 (CV\'s along^2 / across^2 beside).', '',
              '| set | part | MSE flash | posterior | lateral | longitudinal | CV along^2 | CV across^2 | '
              'ML = oracle | oracle lateral lead @1/3/5 s | oracle along bias @5 s |',
              '|---|---|---|---|---|---|---|---|---|---|---|']
    for d in docs:
        for part in ('all', 'before_crossing', 'after_crossing'):
            o = d[part]['oracle']
            mse = o['mse']
            if not mse:
                lines.append(f'| {d["set"]} | {part} | - | - | - | - | - | - | - | - | - |')
                continue
            lead = o['lateral_lead']
            lines.append(f'| {d["set"]} | {part.replace("_", " ")} ({d[part]["oracle_windows"]}) | '
                         f'{_f(mse["flash"][-1], 1)} | {_f(mse["flash"][-1] - mse["oracle"][-1], 1)} | '
                         f'{_f(mse["oracle_across"][-1], 1)} | {_f(mse["oracle_along"][-1], 1)} | '
                         f'{_f(mse["cv_along"][-1], 1)} | {_f(mse["cv_across"][-1], 1)} | '
                         f'{100 * o["ml_is_oracle"]:.0f} % | {_f(lead[0])} / {_f(lead[2])} / {_f(lead[4])} | '
                         f'{_f(o["along_bias"][-1])} |')
    lines += ['', '| set | events | p(true goal) at -3 / -2 / -1 / 0 / +1 / +2 s (mean) | mean first > 0.5 | '
              'median event first > 0.5 | never > 0.5 | check vs scored windows |', '|---|---|---|---|---|---|---|']
    for d in docs:
        r = d.get('recognition')
        if not r:
            continue
        taus = np.asarray(r['taus'])
        pick = [r['mean'][int(np.argmin(np.abs(taus - t)))] for t in (-3, -2, -1, 0, 1, 2)]
        chk = r['check_vs_scored_windows']
        lines.append(f'| {d["set"]} | {r["events"]} | ' + ' / '.join(_f(v) for v in pick) +
                     f' | {_f(r["mean_first_above_half"], 1)} s | {_f(r["event_first_above_half_median"], 1)} s | '
                     f'{r["events_never_above_half"]} | {chk["compared"]} windows, max diff '
                     f'{_f(chk["max_abs_diff"], 6) if chk["max_abs_diff"] is not None else "-"} |')
    if any('follow_lane' in d for d in docs):
        lines += ['', '| set | stratum | windows | flash 1 s | flash 5 s | cv 5 s | flash / cv at 5 s |',
                  '|---|---|---|---|---|---|---|']
        for d in docs:
            for key in ('follow_lane', 'all_windows'):
                if key in d:
                    r = d[key]['rmse']
                    lines.append(f'| {d["set"]} | {key.replace("_", " ")} | {d[key]["windows"]} | '
                                 f'{_f(r["flash"][0])} | {_f(r["flash"][-1])} | {_f(r["cv"][-1])} | '
                                 f'{_f(r["flash"][-1] / r["cv"][-1], 3)} |')
    lines += ['', 'Times: ' + '; '.join(f'{d["set"]} load {d["seconds"]["load"]} s, evaluate '
                                       f'{d["seconds"]["evaluate"]} s, recognition {d["seconds"]["recognition"]} s'
                                       for d in docs)]
    return '\n'.join(lines)


def plot(docs: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=100)
    for d, colour in zip(docs, ('tab:blue', 'tab:orange', 'tab:green', 'tab:red'), strict=False):
        r = d.get('recognition')
        if not r or not r['events']:
            continue
        taus = np.asarray(r['taus'])
        mean = np.array([np.nan if v is None else v for v in r['mean']])
        lo = np.array([np.nan if v is None else v for v in r['q25']])
        hi = np.array([np.nan if v is None else v for v in r['q75']])
        ax.fill_between(taus, lo, hi, color=colour, alpha=0.15, lw=0)
        kind = 'real' if d['data'] == 'real' else 'simulated'
        ax.plot(taus, mean, color=colour, lw=1.8, label=f'{d["set"]} ({kind}, {r["events"]} changes)')
    ax.axvline(0.0, color='k', lw=0.8)
    ax.axhline(0.5, color='grey', lw=0.8, ls='--')
    ax.set_xlabel('time relative to the line crossing [s] (front centre across, Lane_ID changes)')
    ax.set_ylabel('posterior of the true goal')
    ax.set_ylim(0, 1)
    ax.set_title('Posterior of the true goal around lane changes (validation; mean, 25-75 % band)', fontsize=10)
    ax.legend(fontsize=7, loc='upper left')
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--sets', nargs='+', choices=tuple(SETS), default=list(SETS))
    ap.add_argument('--max-vehicles', type=int, default=None, metavar='N',
                    help='replica: the first N validation vehicles (by id) of each file (default: all)')
    ap.add_argument('--recognition-step', type=float, default=0.5, metavar='S',
                    help='grid of the recognition curve [s] (0: no recognition runs)')
    ap.add_argument('--max-events', type=int, default=None, metavar='N',
                    help='recognition: the first N crossings (by vehicle id) of each file')
    ap.add_argument('--set', action='append', default=[], metavar='NAME=VALUE',
                    help='predictor parameter override, e.g. --set inference.lam=1.0')
    ap.add_argument('--change-profile', choices=L.CHANGE_PROFILES, default='expert',
                    help='experiment: the profile of the change-family goals (lanechange.RoutedModel; default '
                    'expert = the shipped routing)')
    ap.add_argument('--with-follow', action='store_true',
                    help='also score the follow-lane windows (their RMSE beside; for an experiment\'s side effects)')
    ap.add_argument('--load', type=Path, nargs='+', metavar='JSON',
                    help='run nothing: read these --json outputs (of one experiment) and write the tables and picture')
    ap.add_argument('--json', type=Path, help='write every figure as JSON')
    ap.add_argument('--markdown', type=Path, help='write the tables')
    ap.add_argument('--plot', type=Path, help='write the recognition picture (PNG)')
    args = ap.parse_args()
    if args.max_vehicles is not None and args.max_vehicles < 1:
        ap.error(f'--max-vehicles must be >= 1, got {args.max_vehicles}')
    if args.recognition_step < 0:
        ap.error(f'--recognition-step must be >= 0, got {args.recognition_step}')
    cfg = _config(args.set)
    docs = []
    if args.load:
        docs = [d for path in args.load for d in json.loads(path.read_text())]
        args.set = docs[0].get('overrides', []) if docs else []
        args.change_profile = docs[0].get('change_profile', 'expert') if docs else 'expert'
        args.sets = []
    for name in args.sets:
        t0 = time.perf_counter()
        doc = analyse(name, cfg=cfg, max_vehicles=args.max_vehicles if SETS[name][1] == 'replica' else None,
                      step=args.recognition_step, max_events=args.max_events, change_profile=args.change_profile,
                      with_follow=args.with_follow)
        doc['overrides'] = args.set
        doc['wall_s'] = round(time.perf_counter() - t0, 1)
        docs.append(doc)
        print(f'{name}: {doc["wall_s"]} s', file=sys.stderr, flush=True)
    text = markdown(docs, args.set, args.change_profile)
    print(text)
    if args.markdown:
        args.markdown.write_text(text + '\n')
    if args.json and not args.load:
        args.json.write_text(json.dumps(_nan_none(docs), indent=1))
    if args.plot:
        plot(docs, args.plot)
    return 0


if __name__ == '__main__':
    sys.exit(main())
