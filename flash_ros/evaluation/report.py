"""Markdown and console tables of an evaluation report (the JSON of `Evaluation.report`).

Kept apart from the evaluator so that the README tables, the demo's console output
and `evaluate --markdown` come from one formatter.
"""

from __future__ import annotations

METRICS = (('rmse', 'RMSE of the most likely trajectory [m]'), ('fde', 'FDE of the most likely trajectory [m]'),
           ('min_ade', 'minADE over all goals [m]'), ('min_fde', 'minFDE over all goals [m]'),
           ('nll', 'NLL of the truth under the predicted mixture [nats]'),
           ('rmse_lon', 'Along-heading RMSE of the most likely trajectory [m] (speed profile)'),
           ('bias_lon', 'Along-heading mean error [m] (negative = predicted behind the truth)'),
           ('rmse_lat', 'Across-heading RMSE of the most likely trajectory [m] (goal and path)'))


def _f(v, nd=2) -> str:
    return '-' if v is None else f'{v:.{nd}f}'


def metric_table(methods: dict, key: str, counts: bool = False) -> list[str]:
    """One metric, one row per method, columns 1..5 s (+ RMSE@5s ratio to CV for RMSE)."""
    ratio = key == 'rmse' and any('rmse_ratio_cv' in r for r in methods.values())
    head = '| method | 1 s | 2 s | 3 s | 4 s | 5 s |' + (' ratio to CV @5 s |' if ratio else '')
    lines = [head, '|---' * (6 + ratio) + '|']
    for m, r in methods.items():
        row = f'| {m} | ' + ' | '.join(_f(v) for v in r.get(key, [None] * 5)) + ' |'
        if ratio:
            row += f' {_f((r.get("rmse_ratio_cv") or [None] * 5)[4], 3)} |'
        lines.append(row)
    if counts and methods:
        first = next(iter(methods.values()))
        lines.append('| samples | ' + ' | '.join(str(c) for c in first['counts']) + ' |' + (' |' if ratio else ''))
    return lines


def calibration_table(doc: dict) -> list[str]:
    """Share of the truth inside the predicted 50 % / 95 % regions at 1..5 s, one row per method and region."""
    lines = ['| method | region | 1 s | 2 s | 3 s | 4 s | 5 s |', '|---|---|---|---|---|---|---|']
    for m, r in doc['methods'].items():
        for key, label in (('coverage_50', 'most likely goal, 50 % ellipse'),
                           ('coverage_95', 'most likely goal, 95 % ellipse'),
                           ('coverage_mixture_95', 'mixture, 95 % region')):
            if key in r:
                lines.append(f'| {m} | {label} | ' + ' | '.join(_pct(v) for v in r[key]) + ' |')
    return lines


def violations_table(doc: dict) -> list[str]:
    """Violating steps and trajectories with any, longitudinal and lateral, per method and for the ground truth."""
    rows = [(m, r['violations']) for m, r in doc['methods'].items() if 'violations' in r]
    if 'ground_truth' in doc:
        rows.append(('ground truth', doc['ground_truth']['violations']))
    if not rows:
        return []
    v0 = rows[0][1]
    lines = [f'Limits: |acceleration| > {v0["accel_limit"]:g} m/s^2, |jerk| > {v0["jerk_limit"]:g} m/s^3, on the '
             f'scored 5 Hz points of the most likely trajectory (and of the truth); steps violating (share of the '
             f'steps judged) and trajectories with any violation (share).', '',
             '| trajectories | lon. accel steps | lat. accel steps | lon. jerk steps | lat. jerk steps | with any '
             'accel (lon / lat) | with any jerk (lon / lat) | with any |', '|---|---|---|---|---|---|---|---|']
    for name, v in rows:
        cells = [f'{v[k]["steps"]} ({_pct(v[k]["share_steps"], 2)})' for k in
                 ('lon_accel', 'lat_accel', 'lon_jerk', 'lat_jerk')]
        acc = f'{_pct(v["lon_accel"]["share_trajectories"])} / {_pct(v["lat_accel"]["share_trajectories"])}'
        jerk = f'{_pct(v["lon_jerk"]["share_trajectories"])} / {_pct(v["lat_jerk"]["share_trajectories"])}'
        lines.append(f'| {name} ({v["trajectories"]}) | ' + ' | '.join(cells)
                     + f' | {acc} | {jerk} | {_pct(v["share_trajectories_any"])} |')
    return lines


def _pct(v, nd=1) -> str:
    return '-' if v is None else f'{100.0 * v:.{nd}f} %'


def settings_line(doc: dict) -> str:
    s = doc['settings']
    mode = ('protocol (each window from an empty posterior 3 s before t)' if s['mode'] == 'protocol'
            else 'stream (continuous state, as deployed)')
    parts = [f'data: **{", ".join(doc["data"])}**', f'mode: {mode}', f'split: {s["split"]}', f'stride: {s["stride"]}']
    if s.get('full_horizon'):
        parts.append('only windows reaching 5 s')
    if s.get('isolate'):
        parts.append('each vehicle predicted alone (no neighbours)')
    if s.get('recorded'):
        parts.append(f'{s["recorded"]}: recorded predictions')
    return '; '.join(parts)


def markdown(doc: dict, title: str = 'Evaluation', command: str | None = None) -> str:
    """The full Markdown report."""
    out = [f'# {title}', '', settings_line(doc) + '.', '',
           f'Inputs: {", ".join(doc["inputs"])}. Windows scored: **{doc["windows"]}** (every method on the same '
           f'windows; {doc["windows_full_horizon"]} reach 5 s; of {doc["windows_total"]} protocol windows, '
           f'missing predictions: {", ".join(f"{m} {n}" for m, n in doc["missing"].items())}).', '']
    if command:
        out += ['```', command, '```', '']
    if doc.get('code'):
        out += [f'Code: commit {doc["code"]}.', '']
    for key, label in METRICS:
        out += [f'## {label}', ''] + metric_table(doc['methods'], key, counts=key == 'rmse') + ['']
    if any('coverage_95' in r for r in doc['methods'].values()):
        out += ['## Calibration: share of the truth inside the predicted regions', ''] + calibration_table(doc) + ['']
    if any('violations' in r for r in doc['methods'].values()):
        out += ['## Physical feasibility: acceleration and jerk limit violations', ''] + violations_table(doc) + ['']
    if any('true_goal_share' in r for r in doc['methods'].values()):
        out += ['Most likely goal of the true family (lane change or not): '
                + ', '.join(f'{m} {_pct(r.get("true_goal_share"))}' for m, r in doc['methods'].items()) + '.', '']
    out += ['## Strata (RMSE of the most likely trajectory [m])', '']
    for name, st in doc['strata'].items():
        out += [f'### {name.replace("_", " ")} ({st["windows"]} windows)', ''] + metric_table(st['methods'], 'rmse',
                                                                                             counts=True) + ['']
    st = doc['full_horizon']
    out += [f'### full horizon only ({st["windows"]} windows reaching 5 s)', ''] + metric_table(st['methods'], 'rmse') \
        + ['']
    if len(doc['by_site']) > 1:
        for site, st in doc['by_site'].items():
            out += [f'### site {site} ({st["windows"]} windows)', ''] + metric_table(st['methods'], 'rmse') + ['']
    if len(doc['by_input']) > 1:
        for name, st in doc['by_input'].items():
            out += [f'### {name} ({st["windows"]} windows)', ''] + metric_table(st['methods'], 'rmse') + ['']
    out += ['## Runtime (this machine)', '', '| method | steps | wall s | ms / step | agents / step | components '
            '(ms / step) |', '|---|---|---|---|---|---|']
    for m, r in doc['runtime'].items():
        if doc['settings'].get('recorded') == m:
            out.append(f'| {m} | {r["steps"]} | - | - | - | recorded messages (the node publishes its processing '
                       f'time on ~/debug/processing_time_ms) |')
            continue
        comp = ', '.join(f'{k} {v:.2f}' for k, v in r['components_ms_per_step'].items())
        out.append(f'| {m} | {r["steps"]} | {r["wall_s"]:.1f} | {r["ms_per_step"]:.2f} | {r["agents_per_step"]:.1f} '
                   f'| {comp} |')
    errs = {m: r for m, r in doc['runtime'].items() if r.get('step_errors')}
    for m, r in errs.items():
        out += ['', f'**{m}: {r["step_errors"]} predictor steps raised** (the predictor was reset, their windows '
                f'are missing); first: `{r["first_error"]}`']
    if doc.get('notes'):
        out += ['', 'Notes: ' + '; '.join(doc['notes']) + '.']
    return '\n'.join(out) + '\n'


def console(doc: dict) -> str:
    """Compact text table for the terminal: RMSE / FDE per method and the ratio to CV."""
    lines = [settings_line(doc).replace('**', ''),
             f'windows: {doc["windows"]} ({doc["windows_full_horizon"]} reach 5 s)',
             f'{"method":8s} {"RMSE 1s":>8s} {"2s":>6s} {"3s":>6s} {"4s":>6s} {"5s":>6s}   {"FDE 5s":>6s} '
             f'{"minFDE5":>7s} {"NLL5":>6s} {"RMSE5/CV":>8s}']
    for m, r in doc['methods'].items():
        ratio = (r.get('rmse_ratio_cv') or [None] * 5)[4]
        lines.append(f'{m:8s} ' + ' '.join(f'{_f(v):>6s}' for v in r['rmse']).rjust(38)
                     + f'   {_f(r["fde"][4]):>6s} {_f(r["min_fde"][4]):>7s} {_f(r["nll"][4]):>6s} {_f(ratio, 3):>8s}')
    for name, st in doc['strata'].items():
        lines.append(f'  {name} ({st["windows"]}): ' + ', '.join(
            f'{m} RMSE5 {_f(r["rmse"][4])}' for m, r in st['methods'].items()))
    return '\n'.join(lines)


def summary(doc: dict) -> str:
    """Compact Markdown for README / docs: RMSE and FDE at 1-5 s, the 5-s diagnostics, strata at 5 s."""
    out = ['RMSE of the most likely trajectory [m]:', ''] + metric_table(doc['methods'], 'rmse', counts=True)
    out += ['', 'FDE of the most likely trajectory [m]:', ''] + metric_table(doc['methods'], 'fde')
    out += ['', 'At 5 s: all goals, NLL, and the most likely error split along / across the heading [m]:', '',
            '| method | minADE | minFDE | NLL | along RMSE | along mean | across RMSE |',
            '|---|---|---|---|---|---|---|']
    for m, r in doc['methods'].items():
        vals = [r.get(k, [None] * 5)[4] for k in ('min_ade', 'min_fde', 'nll', 'rmse_lon', 'bias_lon', 'rmse_lat')]
        out.append(f'| {m} | ' + ' | '.join(_f(v) for v in vals) + ' |')
    out += ['', 'RMSE at 5 s by behaviour [m] (windows reaching 5 s in brackets):', '',
            '| stratum | windows | ' + ' | '.join(doc['methods']) + ' | Flash / CV |',
            '|---' * (len(doc['methods']) + 3) + '|']
    for name, st in doc['strata'].items():
        ms = st['methods']
        ratio = (ms.get('flash', {}).get('rmse_ratio_cv') or [None] * 5)[4]
        n5 = next(iter(ms.values()))['counts'][4] if ms else 0
        out.append(f'| {name.replace("_", " ")} | {st["windows"]} ({n5}) | '
                   + ' | '.join(_f(ms[m]['rmse'][4]) for m in doc['methods']) + f' | {_f(ratio, 3)} |')
    return '\n'.join(out) + '\n'
