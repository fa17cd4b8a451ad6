"""Draw Figs. 2(b) to 11 from the study's results dictionary alone (no model, no solver).

Every ``draw_*`` function takes the whole results dictionary (as returned by
:func:`~hev_cruise_planner.study.compute.compute_study` or loaded from ``figures_data.json``: plain lists,
``None`` for a case without a solution) and a PNG path. A figure may read another figure's entry (Fig. 5
takes the sweet spot from Fig. 2(b)'s, Fig. 7 the mechanism curves from Fig. 9's). Needs matplotlib.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from .data import column
from .plotting import pyplot, save_figure
from .settings import FIGURE_FILES

DPI = 100
PAPER = {  # the paper's published (not held-out) numbers, for the figures' annotations
    'sweet_spot_kw': 18.9, 'sweet_spot_eta': 0.383,
}
FIG9_POWER_MAX_KW = 30.0            # Fig. 9(a): the best-BSFC curve is drawn up to this power
FIG9_ANNOTATED_KMH = (20, 40, 60, 80, 100)
GAIN_MARGIN = 1e-6                  # Fig. 9: a mechanism curve is drawn where it beats E_CS by more than this


def _save(plt, fig, path) -> None:
    """Lay out, write (at DPI; OSError if it cannot be written) and close a figure."""
    fig.tight_layout()
    try:
        save_figure(fig, path, dpi=DPI)
    finally:
        plt.close(fig)


def _arr(values) -> np.ndarray:
    """A list from the data (``None`` where no value) as a float array with NaN."""
    return np.array(values, dtype=float)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def _strategy_is(rows: list[dict], strategy: str) -> np.ndarray:
    return np.array([r.get('strategy') == strategy for r in rows], bool)


def _sweet_spot_kw(data: dict) -> float:
    return data['fig2b']['sweet_spot_kw']


def draw_fig2b(data: dict, path: str) -> None:
    d = data['fig2b']
    plt = pyplot()
    power_kw, eta = _arr(d['curve_power_kw']), _arr(d['curve_efficiency'])
    ps, es = d['sweet_spot_kw'], d['sweet_spot_eta']
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ax.plot(power_kw, eta * 100, label='best-BSFC line, eq. (2) with $P_e+P_0$')
    ax.plot(ps, es * 100, 'o', color='C3', label=f'model sweet spot {ps:.2f} kW, {es * 100:.2f} %')
    ax.plot(PAPER['sweet_spot_kw'], PAPER['sweet_spot_eta'] * 100, 'x', color='k', ms=8,
            label=f"paper's sweet spot {PAPER['sweet_spot_kw']} kW, {PAPER['sweet_spot_eta'] * 100:.1f} %")
    ax.set_xlabel('engine power $P_e$ (kW)')
    ax.set_ylabel('engine efficiency $\\eta_e$ (%)')
    ax.set_title('Fig. 2(b): efficiency of the best-BSFC line')
    ax.set_xlim(0, power_kw[-1])
    ax.set_ylim(0, 42)
    ax.grid(alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    _save(plt, fig, path)


def draw_fig3(data: dict, path: str) -> None:
    d = data['fig3']
    plt = pyplot()
    W, T = np.meshgrid(_arr(d['map_speed_radps']), _arr(d['map_torque_nm']))
    eta = _arr(d['map_efficiency'])
    fig, ax = plt.subplots(figsize=(6.8, 4.6))
    filled = ax.contourf(W, T, eta * 100.0, levels=np.linspace(40, 95, 23), cmap='viridis')
    cs = ax.contour(W, T, eta, levels=[0.6, 0.7, 0.8, 0.85, 0.88, 0.9, 0.92, 0.93], colors='k', linewidths=0.6)
    ax.clabel(cs, fmt=lambda x: f'{x * 100:.0f}%', fontsize=7)
    fig.colorbar(filled, ax=ax, label='efficiency $\\eta_m$ (%)')
    ax.plot(d['torque_limit_speed_radps'], d['torque_limit_nm'], 'r', lw=1.5, label='torque limit')
    for kmh, w in zip(d['marker_speeds_kmh'], d['marker_speeds_radps']):
        ax.axvline(w, color='w', lw=0.8, ls=':')
        ax.text(w + 8, 4.0, f'{kmh} km/h', color='w', fontsize=7, rotation=90, va='bottom')
    ax.set_xlabel('motor speed $\\omega_m$ (rad/s)')
    ax.set_ylabel('motor torque $|T_m|$ (N m)')
    ax.set_title('Fig. 3: motor/generator efficiency (model; same for $\\pm T_m$, eq. 11)', fontsize=10)
    ax.legend(loc='upper right', fontsize=8)
    _save(plt, fig, path)


def _draw_profiles(cases: list[dict], path: str, title: str, show_speed: bool) -> None:
    plt = pyplot()
    rows = 3 if show_speed else 2
    fig, axes = plt.subplots(rows, 1, figsize=(7, 2.4 * rows + 0.6), sharex=True)
    dense = [{k: _arr(v) for k, v in rec['profile'].items()} for rec in cases]
    for i, (rec, d) in enumerate(zip(cases, dense)):
        lab = (f"{rec['target_speed_kmh']:.0f} km/h: {rec['strategy']}, {rec['fuel_l_per_100km']:.2f} l/100 km "
               f"(CS {rec['cs_fuel_l_per_100km']:.2f}, saving {rec['fuel_saving_percent']:.1f} %)")
        ax_i = 0
        if show_speed:
            axes[0].plot(d['t_s'], d['speed_mps'] * 3.6, color=f'C{i}', label=lab)
            ax_i = 1
        axes[ax_i].plot(d['t_s'], d['soc'] * 100.0, color=f'C{i}', label=None if show_speed else lab)
        axes[ax_i + 1].plot(d['t_s'], d['engine_power_w'] / 1e3, color=f'C{i}')
        axes[ax_i + 1].plot(d['t_s'], d['motor_power_w'] / 1e3, color=f'C{i}', ls='--', lw=0.9)
    if show_speed:
        axes[0].set_ylabel('speed (km/h)')
        top = max(float(np.max(d['speed_mps'])) for d in dense) * 3.6
        axes[0].set_ylim(0, top * 1.45)
        axes[0].set_title('(a) speed', fontsize=9, loc='left')
    k = 1 if show_speed else 0
    axes[k].set_ylabel('SOC (%)')
    lo = min(float(np.min(d['soc'])) for d in dense) * 100
    hi = max(float(np.max(d['soc'])) for d in dense) * 100
    pad = max(0.3, 0.15 * (hi - lo))
    axes[k].set_ylim(lo - pad, hi + pad)
    axes[k].set_title(f'({"b" if show_speed else "a"}) SOC', fontsize=9, loc='left')
    axes[k + 1].set_ylabel('power (kW)')
    axes[k + 1].set_xlabel('time (s)')
    axes[k + 1].set_title(f'({"c" if show_speed else "b"}) engine power $P_e$ (solid), motor power $P_m$ '
                          '(dashed, < 0 charging)', fontsize=9, loc='left')
    axes[0].legend(loc='upper right', fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    _save(plt, fig, path)


def draw_fig4(data: dict, path: str) -> None:
    _draw_profiles(data['fig4']['cases'], path, 'Fig. 4: free-speed cruising '
                   f"($t_f$ = {data['settings']['free_horizon_s']:g} s), optimal profiles", True)


def draw_fig6(data: dict, path: str) -> None:
    _draw_profiles(data['fig6']['cases'], path, 'Fig. 6: fixed-speed cruising '
                   f"($t_f$ = {data['settings']['fixed_horizon_s']:g} s), optimal profiles", False)


def _be_line(ax, value, color, label, ls='--'):
    if _is_number(value):
        ax.axvline(value, color=color, ls=ls, lw=1.0, label=label)


def draw_fig5(data: dict, path: str) -> None:
    d = data['fig5']
    rows, be, be_mech = d['rows'], d['break_even_kmh'], d['mechanism_break_even_kmh']
    plt = pyplot()
    v, s = column(rows, 'v_kmh'), column(rows, 'fuel_saving_percent')
    pp = column(rows, 'pulse_engine_power_kw')
    cs = _arr(data['fig9']['full_optimisation']['free_demand_kw'])   # the CS power at the same speeds
    png = _strategy_is(rows, 'speed_png')
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.6, 6.4), sharex=True)
    a1.plot(v, s, 'o-', ms=3, label=f"Speed-PnG (optimum, $t_f$ = {data['settings']['free_horizon_s']:g} s)")
    _be_line(a1, be, 'C3', f'break-even {be:.2f} km/h (saving < 1e-3 %)' if _is_number(be) else '')
    _be_line(a1, be_mech, 'k', f'mechanism: $P_{{CS}} = P_S$ at {be_mech:.2f} km/h' if _is_number(be_mech) else '',
             ls=':')
    a1.set_ylabel('fuel-saving rate $\\eta_F$ (%)')
    a1.set_title('(a) saving against CS', fontsize=9, loc='left')
    a1.legend(fontsize=8)
    a2.plot(v[png], pp[png], 'o-', ms=3, label='mean engine power in the pulse (Speed-PnG points)')
    a2.plot(v, cs, '--', color='0.5', label='CS engine power $P_d$')
    a2.axhline(_sweet_spot_kw(data), color='C3', lw=0.8, ls=':', label='sweet spot $P_S$')
    a2.set_ylabel('engine power (kW)')
    a2.set_xlabel('mean cruising speed (km/h)')
    a2.set_title('(b) average engine power in the pulse phase', fontsize=9, loc='left')
    a2.set_ylim(0, max(30, np.nanmax(pp) * 1.2 if np.any(png) else 30))
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.suptitle('Fig. 5: Speed-PnG (free-speed cruising)', fontsize=10)
    _save(plt, fig, path)


def draw_fig7(data: dict, path: str) -> None:
    d, mech = data['fig7'], data['fig9']['curves']
    rows_opt, be, sweet_kw = d['optimum'], d['break_even_kmh'], _sweet_spot_kw(data)
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.6, 6.6), sharex=True)
    v = column(rows_opt, 'v_kmh')
    soc = _strategy_is(rows_opt, 'soc_png')
    a1.plot(v[soc], column(rows_opt, 'pulse_engine_power_kw')[soc], 'o', ms=4,
            label='SOC-PnG optimum (full optimisation, '
                  f"$t_f$ = {data['settings']['fixed_horizon_s']:g} s)")
    mv, mp_ = _arr(mech['speed_kmh']), _arr(mech['opt_pulse_power_kw'])
    gain = _arr(mech['eta_soc_opt']) > _arr(mech['eta_cs'])
    a1.plot(mv[gain], mp_[gain], '-', color='C1', label='eq. (32) maximiser, real losses')
    a1.axhline(sweet_kw, color='C3', ls=':', lw=0.8, label='sweet spot $P_S$')
    a1.set_ylabel('pulse engine power (kW)')
    a1.set_ylim(0, 25)
    a1.set_title('(a) optimal engine power in the pulse phase', fontsize=9, loc='left')
    a1.legend(fontsize=8)
    for rows, lab, mk, key, color in (
            (rows_opt, 'SOC-PnG optimum', 'o-', 'soc_png', 'C0'),
            (d['sweet_spot_pinned'], f'pinned at the sweet spot ({sweet_kw:.2f} kW)', 's-', 'soc_sweet', 'C1'),
            (d['pinned_12kw'], 'pinned at 12 kW', '^-', 'soc_12kw', 'C2')):
        val = be.get(key)
        a2.plot(column(rows, 'v_kmh'), column(rows, 'fuel_saving_percent'), mk, ms=3, color=color,
                label=lab + (f', break-even {val:.2f} km/h' if _is_number(val) else ''))
        if _is_number(val):
            a2.axvline(val, color=color, ls='--', lw=0.8)
    a2.axhline(0, color='k', lw=0.6)
    a2.set_ylim(-15, None)
    a2.set_ylabel('fuel-saving rate $\\eta_F$ (%)')
    a2.set_xlabel('cruising speed (km/h)')
    a2.set_title('(b) saving against CS (pinned variants shown without falling back to CS;\n'
                 'dashed lines: break-even speeds)', fontsize=9, loc='left')
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.suptitle('Fig. 7: SOC-PnG (fixed-speed cruising)', fontsize=10)
    _save(plt, fig, path)


def draw_fig8(data: dict, path: str) -> None:
    d = data['fig8']
    rows_free, rows_fixed = d['speed_png'], d['soc_png_real']
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.6, 6.4), sharex=True)
    for rows, lab, mk in ((rows_free, 'Speed-PnG', 'o-'), (rows_fixed, 'SOC-PnG (real)', 's-'),
                          (d['soc_png_ideal'], 'SOC-PnG (ideal battery and motor)', '^--')):
        a1.plot(column(rows, 'v_kmh'), column(rows, 'fuel_saving_percent'), mk, ms=3, label=lab)
    a1.set_ylabel('fuel-saving rate $\\eta_F$ (%)')
    a1.set_title('(a) saving against CS', fontsize=9, loc='left')
    a1.legend(fontsize=8)
    v = column(rows_free, 'v_kmh')
    png = _strategy_is(rows_free, 'speed_png')
    a2.plot(v[png], column(rows_free, 'mean_pulse_accel_mps2')[png], 'o-', ms=3,
            label='Speed-PnG: mean dv/dt while the engine is on')
    a2.plot(v[png], column(rows_free, 'peak_pulse_accel_mps2')[png], 'o:', ms=3, color='C0', alpha=0.6,
            label='Speed-PnG: peak dv/dt in the pulse')
    vf = column(rows_fixed, 'v_kmh')
    a2.plot(vf, np.zeros_like(vf), 's-', ms=3, color='C1', label='SOC-PnG real and ideal: 0 (v fixed)')
    a2.set_ylabel('acceleration (m/s$^2$)')
    a2.set_xlabel('mean cruising speed (km/h)')
    a2.set_title('(b) average optimal acceleration in the pulse phase', fontsize=9, loc='left')
    a2.legend(fontsize=8)
    for ax in (a1, a2):
        ax.grid(alpha=0.3)
    fig.suptitle('Fig. 8: Speed-PnG against SOC-PnG (real and ideal)', fontsize=10)
    _save(plt, fig, path)


def draw_fig9(data: dict, path: str) -> None:
    mech, full = data['fig9']['curves'], data['fig9']['full_optimisation']
    rows_fixed, rows_ideal = data['fig7']['optimum'], data['fig8']['soc_png_ideal']
    plt = pyplot()
    ps, es = mech['sweet_spot_kw'], mech['sweet_spot_eta']
    mv, pd, eta_cs = _arr(mech['speed_kmh']), _arr(mech['demand_power_kw']), _arr(mech['eta_cs'])
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.5, 4.8))
    power, eta_line = _arr(data['fig2b']['curve_power_kw']), _arr(data['fig2b']['curve_efficiency'])
    upto = power <= FIG9_POWER_MAX_KW + 1e-9
    a1.plot(power[upto], eta_line[upto] * 100, color='k', lw=1.2,
            label='best-BSFC curve $\\eta(P)$ = CS efficiency $E_{CS}$ at $P = P_d$')
    a1.plot([0, ps], [es * 100, es * 100], color='C0', lw=1.5, label='line G-S: Speed-PnG (lossless buffer)')
    b20 = mech['constant_beta1']
    a1.plot([0, ps], [es * b20 * 100, es * 100], color='C1', lw=1.2, ls='--',
            label=f'line E-S, eq. (31), $\\beta_1$ = {b20:.3f} (20 km/h operating points)')
    a1.plot(pd, _arr(mech['eta_soc_eq31']) * 100, color='C1', lw=1.5,
            label='$E_{SOC}$: eq. (31) with $\\beta_1$ at each speed')
    eta_opt = _arr(mech['eta_soc_opt'])
    pays = eta_opt > eta_cs + GAIN_MARGIN
    a1.plot(pd[pays], eta_opt[pays] * 100, color='C2', lw=1.5,
            label='$E_{SOC}$ at the eq. (32) optimal pulse power (where it beats CS)')
    for key, mk, color, lab in (('free', 'o', 'C0', 'full optimisation, free (Speed-PnG/CS)'),
                                ('fixed', 's', 'C2', 'full optimisation, fixed (SOC-PnG/CS)'),
                                ('ideal', '^', 'C4', 'full optimisation, fixed, ideal')):
        a1.plot(_arr(full[f'{key}_demand_kw']), _arr(full[f'{key}_efficiency']) * 100, mk, ms=4, mfc='none',
                color=color, label=lab)
    t_kmh = mech.get('T_kmh')
    if _is_number(t_kmh):     # point T on the E_CS curve, read off the mechanism table at speed T
        a1.plot(np.interp(t_kmh, mv, pd), np.interp(t_kmh, mv, eta_cs) * 100, 'D', color='C3', ms=6,
                label=f'T: E-S meets $E_{{CS}}$ ({t_kmh:.1f} km/h)')
    a1.plot(ps, es * 100, '*', color='C3', ms=11)
    a1.annotate('S', (ps, es * 100), textcoords='offset points', xytext=(5, 4))
    a1.annotate('G', (0, es * 100), textcoords='offset points', xytext=(3, 4))
    for kmh in FIG9_ANNOTATED_KMH:
        a1.annotate(f'{kmh} km/h', (np.interp(kmh, mv, pd), np.interp(kmh, mv, eta_cs) * 100), fontsize=7,
                    textcoords='offset points', xytext=(4, -12), color='0.35')
    a1.set_xlim(0, 26)
    a1.set_ylim(0, 42)
    a1.set_xlabel('demanded (CS) engine power $P_d$, or engine power $P$ (kW)')
    a1.set_ylabel('average engine-equivalent efficiency (%)')
    a1.set_title('(a) efficiency lines of Section V', fontsize=9, loc='left')
    a1.legend(fontsize=6.5, loc='lower right')
    a1.grid(alpha=0.3)
    gain = pays
    const_be = mech.get('eq32_const_beta_break_even_kmh')
    gain_c = mv <= (const_be if _is_number(const_be) else np.inf)
    a2.plot(mv[gain], _arr(mech['opt_pulse_power_kw'])[gain], color='C2',
            label='eq. (32), real losses at the operating points')
    a2.plot(mv[gain_c], _arr(mech['opt_pulse_power_const_beta_kw'])[gain_c], color='C1', ls='--',
            label=f'eq. (33), constant $\\beta_1$ = {b20:.3f}')
    gain_i = _arr(mech['eta_soc_ideal_opt']) > eta_cs + GAIN_MARGIN
    a2.plot(mv[gain_i], _arr(mech['opt_pulse_power_ideal_kw'])[gain_i], color='C4', ls=':',
            label='ideal battery and motor ($\\beta_1$ = 1)')
    for rows, mk, color, lab in ((rows_fixed, 's', 'C2', 'full optimisation, real'),
                                 (rows_ideal, '^', 'C4', 'full optimisation, ideal')):
        soc = _strategy_is(rows, 'soc_png')
        a2.plot(column(rows, 'v_kmh')[soc], column(rows, 'pulse_engine_power_kw')[soc], mk, color=color, ms=5,
                mfc='none', label=lab)
    a2.set_xlabel('cruising speed (km/h)')
    a2.set_ylabel('optimal pulse engine power (kW)')
    a2.set_ylim(0, 25)
    a2.set_title('(b) optimal pulse power of SOC-PnG, eqs. (32)-(33), where SOC-PnG beats CS\n'
                 '(below ~14 km/h the CVT ratio bound caps the engine)', fontsize=9, loc='left')
    a2.legend(fontsize=7, loc='lower left')
    a2.grid(alpha=0.3)
    fig.suptitle('Fig. 9: fuel-saving mechanism, computed from the model '
                 f"(Speed-PnG break-even predicted at {mech['speed_png_break_even_kmh']:.1f} km/h)", fontsize=10)
    _save(plt, fig, path)


def _map(ax, fig, speeds, accels, z, title, cmap, levels, cbar_label):
    X, Y = np.meshgrid(speeds, accels)
    zc = np.clip(z, levels[0], levels[-1])
    cf = ax.contourf(X, Y, zc, levels=levels, cmap=cmap, extend='neither')
    step = 10.0 if levels[-1] - levels[0] > 30 else 1.0
    iso = [x for x in np.arange(math.ceil(levels[0] / step) * step, levels[-1] + 1e-9, step) if abs(x) > 1e-9]
    if iso:
        ci = ax.contour(X, Y, z, levels=iso, colors='w', linewidths=0.6, alpha=0.8)
        ax.clabel(ci, fmt='%g', fontsize=7)
    c0 = ax.contour(X, Y, z, levels=[0.0], colors='k', linewidths=1.2)
    if c0.allsegs and any(len(s) for s in c0.allsegs[0]):
        ax.clabel(c0, fmt='0', fontsize=7)
    ax.plot(X.ravel(), Y.ravel(), '.', color='0.3', ms=2)
    bad = ~np.isfinite(z)
    if np.any(bad):
        ax.plot(X[bad], Y[bad], 'x', color='r', ms=5, label='no verified solution')
        ax.legend(fontsize=7, loc='upper right')
    ax.set_yscale('log')
    ax.set_xlabel('mean cruising speed (km/h)')
    ax.set_ylabel('acceleration cap in the pulse (m/s$^2$)')
    ax.set_title(title, fontsize=9, loc='left')
    fig.colorbar(cf, ax=ax, label=cbar_label)


def draw_fig10(data: dict, path: str) -> None:
    d = data['fig10']
    plt = pyplot()
    speeds, accels = _arr(d['speeds_kmh']), _arr(d['accels_mps2'])
    za, zb = _arr(d['rule_a_saving_percent']), _arr(d['rule_b_saving_percent'])
    both = np.concatenate([za.ravel(), zb.ravel()])
    top = max(5.0, float(np.nanmax(both))) if np.any(np.isfinite(za)) else 5.0
    low = min(0.0, float(np.nanmin(both))) if np.any(np.isfinite(za)) else 0.0
    levels = np.arange(math.floor(low / 5) * 5, math.ceil(top / 5) * 5 + 2.5, 2.5)
    if len(levels) < 3:
        levels = np.linspace(low - 1, top + 1, 5)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.5, 4.6))
    _map(a1, fig, speeds, accels, za, '(a) Rule A: engine at the sweet spot, surplus to the battery', 'viridis',
         levels, 'fuel-saving rate $\\eta_F$ (%)')
    _map(a2, fig, speeds, accels, zb, '(b) Rule B: battery unused, engine power lowered', 'viridis',
         levels, 'fuel-saving rate $\\eta_F$ (%)')
    fig.suptitle('Fig. 10: fuel saving of the compromise rules (free-speed cruising, '
                 f"$t_f$ = {data['settings']['rule_horizon_s']:g} s; black line: saving = 0)", fontsize=10)
    _save(plt, fig, path)


def draw_fig11(data: dict, path: str) -> None:
    d = data['fig11']
    plt = pyplot()
    diff = _arr(d['a_minus_b_percent_points'])
    m = float(np.nanmax(np.abs(diff))) if np.any(np.isfinite(diff)) else 1.0
    m = max(1.0, math.ceil(m))
    levels = np.linspace(-m, m, 21)
    fig, ax = plt.subplots(figsize=(6.8, 4.8))
    _map(ax, fig, _arr(d['speeds_kmh']), _arr(d['accels_mps2']), diff,
         'A minus B (> 0, blue: Rule A saves more; < 0, red: Rule B saves more)', 'RdBu', levels,
         'saving of Rule A minus Rule B (percentage points)')
    fig.suptitle('Fig. 11: comparison of Rule A and Rule B', fontsize=10)
    _save(plt, fig, path)


DRAWERS = {'fig2b': draw_fig2b, 'fig3': draw_fig3, 'fig4': draw_fig4, 'fig5': draw_fig5, 'fig6': draw_fig6,
           'fig7': draw_fig7, 'fig8': draw_fig8, 'fig9': draw_fig9, 'fig10': draw_fig10, 'fig11': draw_fig11}


def draw_all(data: dict, out_dir: str, log=None, keys=None) -> dict:
    """Draw every figure of ``data`` (or those named in ``keys``) into ``out_dir`` (names:
    :data:`FIGURE_FILES`); returns {key: s}."""
    os.makedirs(out_dir, exist_ok=True)
    seconds = {}
    for key, draw in DRAWERS.items():
        if keys is not None and key not in keys:
            continue
        path = os.path.join(out_dir, FIGURE_FILES[key])
        t0 = time.perf_counter()
        draw(data, path)
        seconds[key] = time.perf_counter() - t0
        if log:
            log(f'{key}: drawn in {seconds[key]:.2f} s -> {path}')
    return seconds
