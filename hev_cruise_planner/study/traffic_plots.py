"""The traffic study's figures (:mod:`.traffic`), drawn from its rows alone (a saved ``--json`` file redraws them).

- :func:`plot_fuel`: fuel per cycle, the follower against the ACC, in the harness and in SUMO, the saving written
  above each pair;
- :func:`plot_gap_speed`: for each cycle, the lead's and both egos' speeds over time, and both egos' gaps with the
  band ``[d0 + h_min v, d0 + h_max v]`` of the follower's speed.

Needs matplotlib.
"""

from __future__ import annotations

import numpy as np

from .plotting import pyplot, save_figure
from .traffic import cycle_name

FOLLOWER_COLOUR, ACC_COLOUR, LEAD_COLOUR = 'C0', 'C3', '0.35'


def _ok(rows):
    return [r for r in rows if r.get('success')]


def plot_fuel(rows: list[dict], path: str) -> None:
    """Bars of fuel (l/100 km, the SOC difference as fuel) per cycle and traffic, follower beside ACC."""
    plt = pyplot()
    rows = _ok(rows)
    if not rows:
        raise ValueError('no successful drive to draw')
    cycles = list(dict.fromkeys((cycle_name(r), r['case'].get('mode', 'free')) for r in rows))
    several_modes = len({m for _, m in cycles}) > 1
    traffic = sorted({r['case']['followers'] for r in rows})
    fig, ax = plt.subplots(figsize=(1.9 + 1.5 * len(cycles) * len(traffic), 4.0))
    width = 0.8 / (2 * len(traffic))
    for i, c in enumerate(cycles):
        for j, n in enumerate(traffic):
            r = next((r for r in rows if (cycle_name(r), r['case'].get('mode', 'free')) == c
                      and r['case']['followers'] == n), None)
            if r is None:
                continue
            x = i + (2 * j - len(traffic) + 0.5) * width
            where = 'harness' if n == 0 else f'SUMO, {n} followers'
            ax.bar(x, r['baseline_corrected_fuel_l_per_100km'], width, color=ACC_COLOUR, alpha=0.45 + 0.4 * j,
                   label=f'ACC ({where})' if i == 0 else None)
            ax.bar(x + width, r['corrected_fuel_l_per_100km'], width, color=FOLLOWER_COLOUR, alpha=0.45 + 0.4 * j,
                   label=f'follower ({where})' if i == 0 else None)
            top = max(r['baseline_corrected_fuel_l_per_100km'], r['corrected_fuel_l_per_100km'])
            ax.text(x + 0.5 * width, top * 1.01, f"{r['fuel_saving_percent']:+.2f} %", ha='center', va='bottom',
                    fontsize=7)
    ax.set_xticks(range(len(cycles)), [f'{c} lead, {m} mode' if several_modes else f'{c} lead' for c, m in cycles],
                  fontsize=7 if several_modes else None)
    ax.set_ylabel('fuel, l/100 km (SOC difference as fuel)')
    ax.set_title('Behind a lead: the follower against the ACC on the same plant (saving above each pair)',
                 fontsize=9, loc='left')
    ax.grid(axis='y', alpha=0.3)
    ax.set_ylim(0.0, 1.4 * max(max(r['baseline_corrected_fuel_l_per_100km'], r['corrected_fuel_l_per_100km'])
                               for r in rows))
    ax.legend(fontsize=7, loc='upper left', ncol=len(traffic))
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def plot_gap_speed(rows: list[dict], path: str, followers: int = 0) -> None:
    """Speed (top) and gap (bottom) over time, one column per cycle, for the rows with ``followers`` SUMO cars
    behind (0: the harness)."""
    plt = pyplot()
    rows = [r for r in _ok(rows) if r['case']['followers'] == followers and r.get('traces')]
    if not rows:
        raise ValueError(f'no successful drive with {followers} followers to draw')
    fig, axes = plt.subplots(2, len(rows), figsize=(4.6 * len(rows), 5.6), squeeze=False, sharex='col')
    for k, r in enumerate(rows):
        f, a = r['traces']['follower'], r['traces']['acc']
        t = np.asarray(f['t_s'])
        band = r['gap_band']
        top, bottom = axes[0][k], axes[1][k]
        _speeds(top, f, a)
        top.set_title(f"{cycle_name(r)} lead, {r['case'].get('mode', 'free')} mode: follower "
                      f"{r['fuel_saving_percent']:+.2f} % fuel against the ACC",
                      fontsize=9, loc='left')
        _band_and_acc_gap(bottom, f, a, band)
        bottom.plot(t, np.asarray(f['gap_m']), color=FOLLOWER_COLOUR, lw=0.8, label='follower')
        bottom.set_ylabel('gap to the lead (m)')
        bottom.set_xlabel('time (s)')
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc='upper right')
    where = 'the following harness' if followers == 0 else f'SUMO with {followers} followers'
    fig.suptitle(f'Following a lead in {where}: speed and gap, the follower against the ACC '
                 '(traces every 1 s)', fontsize=9)
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)


def _speeds(ax, f: dict, a: dict) -> None:
    """The lead's, the ACC's and the follower's speed, km/h (traces ``f`` of the follower, ``a`` of the ACC)."""
    ax.plot(np.asarray(f['t_s']), np.asarray(f['lead_speed_mps']) * 3.6, color=LEAD_COLOUR, lw=0.8, label='lead')
    ax.plot(np.asarray(a['t_s']), np.asarray(a['speed_mps']) * 3.6, color=ACC_COLOUR, lw=0.8, label='ACC')
    ax.plot(np.asarray(f['t_s']), np.asarray(f['speed_mps']) * 3.6, color=FOLLOWER_COLOUR, lw=0.8, label='follower')
    ax.set_ylabel('speed (km/h)')


def _band_and_acc_gap(ax, f: dict, a: dict, band: dict) -> None:
    """The follower's gap band at its speed (d0 + [h_min, h_max] v) and the ACC's gap, m."""
    t, v = np.asarray(f['t_s']), np.asarray(f['speed_mps'])
    lo = band['standstill_gap_m'] + band['min_time_gap_s'] * v
    hi = band['standstill_gap_m'] + band['max_time_gap_s'] * v
    ax.fill_between(t, lo, hi, color=FOLLOWER_COLOUR, alpha=0.12, lw=0,
                    label=f"band d0 + [{band['min_time_gap_s']:g}, {band['max_time_gap_s']:g}] s x v (follower)")
    ax.plot(np.asarray(a['t_s']), np.asarray(a['gap_m']), color=ACC_COLOUR, lw=0.8, label='ACC')


def plot_following(report: dict, follower, acc, path: str) -> None:
    """One drive pair of ``closed-loop --lead-cycle ... --plot``, every step: speeds (the lead, the follower and
    the ACC; top), gaps with the follower's band (middle; the steps where the safety filter commanded the
    follower marked) and both egos' engine power (bottom). ``follower``/``acc``: the drives'
    :class:`~..traffic.following.FollowingResult`, ``report``: the JSON report of the pair."""
    plt = pyplot()
    f, a = follower.traces, acc.traces
    t = np.asarray(f['t_s'])
    band = report['gap_band']
    fig, (top, middle, bottom) = plt.subplots(3, 1, figsize=(9.0, 7.6), sharex=True)
    try:
        _speeds(top, f, a)
        top.set_title(f"behind {report['lead']}: follower {report['fuel_saving_percent']:+.2f} % fuel against the "
                      f"ACC, {report['collisions']} collisions, min gap {report['min_gap_m']:.1f} m", fontsize=9,
                      loc='left')
        _band_and_acc_gap(middle, f, a, band)
        gap = np.asarray(f['gap_m'])
        middle.plot(t, gap, color=FOLLOWER_COLOUR, lw=0.8, label='follower')
        over = np.asarray(f['overridden'], dtype=bool)
        if np.any(over):
            middle.plot(t[:-1][over], gap[:-1][over], 'x', color='k', ms=3,
                        label=f'safety filter commanded ({over.mean() * 100:.2f} % of steps)')
        middle.set_ylabel('gap to the lead (m)')
        bottom.plot(np.asarray(a['t_s'])[:-1], np.asarray(a['engine_power_w']) / 1e3, color=ACC_COLOUR, lw=0.6,
                    label='ACC')
        bottom.plot(t[:-1], np.asarray(f['engine_power_w']) / 1e3, color=FOLLOWER_COLOUR, lw=0.6, label='follower')
        bottom.set_ylabel('engine power (kW)')
        bottom.set_xlabel('time (s)')
        for ax in (top, middle, bottom):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc='upper right')
        fig.tight_layout()
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
