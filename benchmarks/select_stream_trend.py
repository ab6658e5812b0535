"""Whether the context-free expert should read the stream trend (`train --stream-trend`), chosen on validation data.

    .venv/bin/python benchmarks/select_stream_trend.py [--cache data/profiles] [--out out/select_stream_trend]
        [--variants shipped retrained trend trend+mean mean] [--retrain] [--seed 0]

Variants of the context-free expert `follow_f0` (docs/profiles.md, "Decisions"), each trained alone exactly as
`train` trains it (the rows of `cli.train.training_data` and `learning.training.expert_rows`, the shipped settings:
batch 1024, 10 epochs, lr 1e-3, seed 0, real samples x 100, smoothed copies 7 and 21 frames); the other 19 experts
and the baselines are the shipped ones:
- `shipped`: flash_ros/models as bundled, not retrained;
- `trend`: `--stream-trend` (decision 2 stands: each recording's stream mean removed from the targets);
- `trend+mean`: `--stream-trend --keep-stream-mean` (the trend input in place of decision 2);
- `retrained`: no option: the control, today's `train` for this expert (bit for bit the context-free expert of a
  full `train` run on the same samples; the shipped weights are older);
- `mean`: `--keep-stream-mean` alone (decision 2 undone without the trend input; for reference).
A variant's model folder (all 20 experts) under --out is reused unless --retrain.

Scored on validation data only (protocol split `val`; never a test split, the real I-80 scene or the ego scenes):
- `US-101 val, alone`: each real validation vehicle built with no other vehicle present: no one in view, every
  sample to the context-free expert;
- `US-101 val, with leader`: the subset's validation samples of train's cache (every subset vehicle of the frame
  and the reconstructed Space_Headway leaders present, as `train` sees them), each through the context-free
  expert (`f0`: as if no one were ahead; the trend input still sees the leader and the subset vehicles in view) and
  routed to its expert (`routed`: follow_f0 only for the samples with no one ahead);
- `US-101 val, subset, no one ahead`: the subset as recorded, without the reconstructed leaders, its validation
  samples with no subset vehicle ahead (follow_f0's own; the subset vehicles on other lanes or behind are in view,
  the leader that the subset lacks is not);
- `replica val, 0-front`: the simulated replica's validation follow samples with no one ahead (follow_f0's own).
Cell: RMSE of the distance at 1 s / 5 s over CV's on the same samples, then the MNLL [nats, mean over the 5
horizons]; the CV row gives CV's MNLL. Needs `make replica` and the sample cache of `train` at this SAMPLE_VERSION
(built into --cache if missing). About 1 min to train a variant (2 with --stream-trend), 1 min to score, 2-core VM.
"""

from __future__ import annotations

import argparse
import inspect
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.cli import train as train_cli  # noqa: E402
from flash_ros.data import protocol  # noqa: E402
from flash_ros.data.ngsim import read_ngsim  # noqa: E402
from flash_ros.learning.samples import Samples, build_samples, load_sources  # noqa: E402
from flash_ros.map.roadmap import RoadMap  # noqa: E402
from flash_ros.profiles.experts import ProfileModel, cv_mean, gaussian_nll  # noqa: E402
from flash_ros.profiles.layout import EXPERTS, ProfileInputs  # noqa: E402

US101 = ROOT.parent / 'shared' / 'ngsim' / 'us101' / 'us101_subset_0750am-0805am.csv.gz'
MODELS = ROOT / 'flash_ros' / 'models'
#: The `train` settings the selection started from, given before every variant's flags so that these mean what
#: they meant when the choices were made (train's defaults then; its defaults now are the settings chosen): no
#: stream trend, no real change-lane samples, the real subset also smoothed over SMOOTH_FRAMES.
SELECTION_BASE = ['--no-stream-trend', '--real-changes', '0', '--smooth-frames', *map(str, train_cli.SMOOTH_FRAMES)]
VARIANTS = {'shipped': None, 'trend': ['--stream-trend'], 'trend+mean': ['--stream-trend', '--keep-stream-mean'],
            'mean': ['--keep-stream-mean'], 'retrained': []}
DEFAULT_VARIANTS = ('shipped', 'retrained', 'trend', 'trend+mean', 'mean')


def train_context_free(flags: list[str], sources: dict[str, Samples], replica: Path, us101: Path):
    """The context-free expert as `train <flags>` trains it on `sources` (the rows `train_collection` gives it)."""
    from flash_ros.learning.training import TrainSettings, expert_mask, expert_rows, fit_expert, train_collection

    args = train_cli.parse_args(['--replica', str(replica), '--us101', str(us101), '--out', '-', *SELECTION_BASE,
                                 *flags])
    data = train_cli.training_data(args, sources)
    spec = EXPERTS[0]
    ti, vi = data.train.inputs, data.val.inputs
    rows = expert_mask(spec, ti.change, ti.n_front, ti.n_side)
    val = np.flatnonzero(expert_mask(spec, vi.change, vi.n_front, vi.n_side))
    max_val = inspect.signature(train_collection).parameters['max_val'].default
    if val.size > max_val:  # evenly spaced, as train_collection
        val = val[np.linspace(0, val.size - 1, max_val).round().astype(np.int64)]
    x, d = expert_rows(spec, ti.x, data.train.dist, rows, data.offset, stream_trend=args.stream_trend)
    xv, dv = expert_rows(spec, vi.x, data.val.dist, val, data.offset_v, stream_trend=args.stream_trend)
    st = TrainSettings(args.follow_batch, args.follow_epochs, args.lr, args.seed, args.target == 'residual',
                       True if args.speed_level else None, stream_trend=args.stream_trend)
    e = fit_expert(0, x, d, xv, dv, st)
    e.card['stream_mean_removed'] = {k: [round(float(v), 4) for v in mu] for k, mu in data.means.items()}
    e.card['trained_by'] = ('benchmarks/select_stream_trend.py: the context-free expert alone, as `train '
                            + ' '.join(flags) + '`')
    return e


def variant_folder(name: str, out: Path, sources, replica: Path, us101: Path, retrain: bool, seed: int) -> Path:
    """The model folder of a variant: the shipped one, or the shipped experts with a retrained context-free expert."""
    if VARIANTS[name] is None:
        return MODELS
    folder = out / (name if seed == 0 else f'{name}_seed{seed}')
    if (folder / 'expert_19.npz').is_file() and not retrain:
        return folder
    t0 = time.perf_counter()
    e = train_context_free([*VARIANTS[name], '--seed', str(seed)], sources(), replica, us101)
    shipped = ProfileModel.load(MODELS)
    if folder.exists():
        shutil.rmtree(folder)
    ProfileModel([e, *shipped.experts[1:]], shipped.baselines, str(folder)).save(folder)
    print(f'{name}: trained in {time.perf_counter() - t0:.0f} s ({e.card["train_samples"]:,} rows, best epoch '
          f'{e.card["best_epoch"]}, val NLL {e.card["val_nll"]})', file=sys.stderr, flush=True)
    return folder


def alone_val(path: Path) -> Samples:
    """Follow samples of the real subset's validation vehicles, each built with no other vehicle present."""
    rows = read_ngsim(path, site='us101').rows
    split = protocol.row_split_code(rows)
    roadmap = RoadMap.for_site('us101')
    val = protocol.SPLITS.index('val')
    parts = []
    for v in np.unique(rows['vehicle'][split == val]):
        m = rows['vehicle'] == v
        parts.append(build_samples(rows[m], roadmap, 'us101', None, follow_stride=10, change_stride=10,
                                   follow_only=True, split_labels=split[m]))
    return Samples.concat(parts).of_split('val')


def subset_no_one_ahead(path: Path) -> Samples:
    """Follow samples of the real subset's validation vehicles, every subset vehicle of the frame present but no
    reconstructed leader, that have no one ahead."""
    rows = read_ngsim(path, site='us101').rows
    s = build_samples(rows, RoadMap.for_site('us101'), 'us101', 'val', follow_stride=10, change_stride=10,
                      follow_only=True)
    return s.take(s.inputs.n_front == 0)


def cell(mean, var, s: Samples) -> str:
    cv = cv_mean(s.inputs.speed)
    f, c = (np.sqrt(((m - s.dist) ** 2).mean(axis=0)) for m in (mean, cv))
    return f'{f[0] / c[0]:.3f} / {f[-1] / c[-1]:.3f}, {gaussian_nll(s.dist, mean, var).mean():.3f}'


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--replica', type=Path, default=ROOT / 'data' / 'replica')
    p.add_argument('--us101', type=Path, default=US101)
    p.add_argument('--cache', type=Path, default=ROOT / 'data' / 'profiles', help="train's sample cache folder")
    p.add_argument('--out', type=Path, default=ROOT / 'out' / 'select_stream_trend', help='variant model folders')
    p.add_argument('--variants', nargs='+', default=list(DEFAULT_VARIANTS), choices=list(VARIANTS))
    p.add_argument('--retrain', action='store_true', help='train a variant again although its folder has a model')
    p.add_argument('--seed', type=int, default=0,
                   help="train's --seed for the retrained variants (their folders: <variant>_seed<N>)")
    args = p.parse_args()
    import torch

    torch.set_num_threads(1)
    np.seterr(all='ignore')
    t0 = time.perf_counter()
    loaded = {}

    def sources():
        if not loaded:
            loaded.update(load_sources(args.replica, args.us101, args.cache, follow_stride=10, change_stride=5,
                                       smooth=train_cli.SMOOTH_FRAMES))
        return loaded

    folders = {n if VARIANTS[n] is None or args.seed == 0 else f'{n} (seed {args.seed})':
               variant_folder(n, args.out, sources, args.replica, args.us101, args.retrain, args.seed)
               for n in args.variants}
    src = sources()
    real = src[next(k for k in src if k.startswith('real:') and ':smooth' not in k)].of_split('val')
    rep = Samples.concat([s.of_split('val') for k, s in src.items() if k.startswith('replica:')])
    rep0 = rep.take(~rep.inputs.change & (rep.inputs.n_front == 0))
    alone = alone_val(args.us101)
    real_f0 = Samples(ProfileInputs(real.inputs.x, np.zeros(len(real), np.int64), real.inputs.change,
                                    np.zeros(len(real), np.int64), real.inputs.n_side), real.dist, real.vehicle,
                      real.frame, real.source, real.split)
    subset = subset_no_one_ahead(args.us101)
    sets = {'US-101 val, alone': alone, 'US-101 val, with leader, f0': real_f0,
            'US-101 val, with leader, routed': real, 'US-101 val, subset, no one ahead': subset,
            'replica val, 0-front': rep0}
    assert all(np.all(s.inputs.expert == 0) for s in (alone, real_f0, subset, rep0))
    print('someone in view: ' + ', '.join(f'{k} {s.inputs.x[:, -1].mean():.1%}' for k, s in sets.items())
          + f'; with leader, no one ahead: {(real.inputs.n_front == 0).mean():.1%}', file=sys.stderr)
    print('| variant | ' + ' | '.join(f'{k} ({len(s):,})' for k, s in sets.items()) + ' |')
    print('|---|' + '---|' * len(sets))
    base = ProfileModel.load(MODELS)
    print('| CV | ' + ' | '.join(cell(*base.cv(s.inputs), s) for s in sets.values()) + ' |')
    for name, folder in folders.items():
        model = ProfileModel.load(folder)
        print(f'| {name} | ' + ' | '.join(cell(*model.predict(s.inputs), s) for s in sets.values()) + ' |')
    print('\nCell: RMSE at 1 s / at 5 s of the distance along the path over CV on the same samples (below 1: better '
          f'than CV), MNLL [nats]. {time.perf_counter() - t0:.0f} s.')
    return 0


if __name__ == '__main__':
    sys.exit(main())
