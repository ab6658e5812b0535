"""Scenario figures of issue 6: is the true goal the most likely at the moment of the manoeuvre?

    .venv/bin/python benchmarks/core_scenarios.py [--real]

Data: the committed *simulated replica* samples (2 min of US-101, 1 min of I-80, every
frame, all vehicles together) and, with `--real`, the *real NGSIM* US-101 subset (290
vehicles without most of their neighbours, lanes from the map). Definitions (events, the
moment, the true goal): `flash_ros/scenarios.py`; the test `test/test_core_scenarios.py`
asserts >= 70 % on the replica samples. Prints a Markdown table per kind of manoeuvre.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flash_ros.config import PredictorConfig  # noqa: E402
from flash_ros.data.ngsim import frames, read_ngsim  # noqa: E402
from flash_ros.evaluation.scenarios import evaluate, summary  # noqa: E402
from flash_ros.predictor import Predictor  # noqa: E402

SHARED = ROOT.parent / 'shared' / 'ngsim'
DATA = [('US-101 replica sample (simulated)', 'replica/sample-us101-0750am-0752am.txt.gz', 'us101'),
        ('I-80 replica sample (simulated)', 'replica/sample-i80-0400-0401.txt.gz', 'i80')]
REAL = ('US-101 subset (real NGSIM)', 'us101/us101_subset_0750am-0805am.csv.gz', 'us101')


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--real', action='store_true', help='also the real US-101 subset (a few minutes)')
    p.add_argument('--shared', type=Path, default=SHARED)
    args = p.parse_args()
    print('| data | exit | merge | change | all |')
    print('|---|---|---|---|---|')
    for name, rel, site in DATA + ([REAL] if args.real else []):
        rows = read_ngsim(args.shared / rel, site=site).rows
        score = summary(evaluate(Predictor(PredictorConfig(site=site)), rows, site, frames(rows)))
        cells = [f'{score[k][0]}/{score[k][1]}' if k in score and score[k][1] else '-'
                 for k in ('exit', 'merge', 'change')]
        ok, n = score['all']
        print(f'| {name} | ' + ' | '.join(cells) + f' | **{ok}/{n} ({100 * ok / n:.1f} %)** |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
