"""Plots of single plans (Fig. 4 / 6 style) and of the motor efficiency map (Fig. 3). Needs matplotlib."""

from __future__ import annotations

import numpy as np

from ..vehicle import model
from ..vehicle.params import HEVParams


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_plan(plan, path: str, period_s: float | None = None) -> None:
    """Speed, SOC, engine and motor power of one plan against time, like the paper's Fig. 4 / Fig. 6."""
    plt = pyplot()
    dense = plan.resample(period_s or plan.horizon_s / 400.0)
    nodes = plan.trajectory()
    fig, axes = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    axes[0].plot(dense['t_s'], dense['speed_mps'] * 3.6, label='plan (interpolated)')
    axes[0].plot(nodes['t_s'], nodes['speed_mps'] * 3.6, 'o', ms=3, label='LGL points')
    axes[0].axhline(plan.target_speed_mps * 3.6, color='0.6', lw=0.8, ls='--', label='target')
    axes[0].set_ylabel('speed (km/h)')
    axes[1].plot(dense['t_s'], dense['soc'] * 100.0)
    axes[1].plot(nodes['t_s'], nodes['soc'] * 100.0, 'o', ms=3)
    axes[1].set_ylabel('SOC (%)')
    # a constant speed or SOC shows as a flat line, not as rounding noise around an offset
    _centred_limits(axes[0], dense['speed_mps'] * 3.6, min_half_range=1.0)
    _centred_limits(axes[1], dense['soc'] * 100.0, min_half_range=0.5)
    axes[2].plot(dense['t_s'], dense['engine_power_w'] / 1e3, label='engine $P_e$')
    axes[2].plot(dense['t_s'], dense['motor_power_w'] / 1e3, label='motor $P_m$')
    axes[2].plot(nodes['t_s'], nodes['engine_power_w'] / 1e3, 'o', ms=3, color='C0')
    axes[2].set_ylabel('power (kW)')
    axes[2].set_xlabel('time (s)')
    for t in plan.knot_times_s:
        for ax in axes:
            ax.axvline(t, color='0.8', lw=0.8)
    axes[0].legend(loc='best', fontsize=8)
    axes[2].legend(loc='best', fontsize=8)
    fig.suptitle(f'{plan.mode} cruising at {plan.target_speed_mps * 3.6:.0f} km/h: {plan.strategy}, '
                 f'{plan.fuel_l_per_100km:.3f} l/100 km (CS {plan.cs_fuel_l_per_100km:.3f})', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _centred_limits(ax, values, min_half_range: float) -> None:
    """y-limits around the data's mid-range, at least +-min_half_range wide, with plain tick labels."""
    lo, hi = float(np.min(values)), float(np.max(values))
    half = max(0.5 * (hi - lo) * 1.15, min_half_range)
    ax.set_ylim(0.5 * (lo + hi) - half, 0.5 * (lo + hi) + half)
    ax.ticklabel_format(axis='y', useOffset=False, style='plain')


def motor_map_grid(p: HEVParams, n_speed: int = 121, n_torque: int = 101):
    """(speed rad/s, torque N m, efficiency) on a grid, NaN outside the torque/power envelope."""
    w = np.linspace(10.0, p.motor.speed_max, n_speed)
    t = np.linspace(0.0, p.motor.torque_max, n_torque)
    W, T = np.meshgrid(w, t)
    eta = model.motor_efficiency(p, W, T)
    eta = np.where(T * W <= p.motor.power_max * (1 + 1e-9), eta, np.nan)
    return W, T, eta


def plot_motor_map(p: HEVParams, path: str) -> None:
    """eta_m over motor speed and torque (motoring half; generating is the mirror image, eq. 11)."""
    plt = pyplot()
    W, T, eta = motor_map_grid(p)
    fig, ax = plt.subplots(figsize=(7, 4.8))
    levels = [0.5, 0.6, 0.7, 0.75, 0.8, 0.84, 0.86, 0.88, 0.9, 0.91, 0.92, 0.93]
    cs = ax.contour(W, T, eta, levels=levels, colors='k', linewidths=0.7)
    ax.clabel(cs, fmt=lambda x: f'{x * 100:.0f}%', fontsize=7)
    filled = ax.contourf(W, T, eta * 100.0, levels=np.linspace(40, 95, 23), cmap='viridis')
    fig.colorbar(filled, ax=ax, label='efficiency (%)')
    w_env = np.linspace(10.0, p.motor.speed_max, 300)
    ax.plot(w_env, np.minimum(p.motor.torque_max, p.motor.power_max / w_env), 'r', lw=1.5,
            label='torque limit')
    ax.set_xlabel('motor speed $\\omega_m$ (rad/s)')
    ax.set_ylabel('motor torque $|T_m|$ (N m)')
    ax.set_title('Motor/generator efficiency $\\eta_m(\\omega_m, T_m)$ (symmetric in torque, eq. 11)')
    ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_drive(results, path: str, title: str | None = None) -> None:
    """Speed, SOC, grade and powers over distance of closed-loop drives (e.g. planner against baseline).

    ``results``: one or more :class:`hev_cruise_planner.sim.drive.DriveResult` on the same road; each is drawn
    in its own colour and labelled with its controller's name.
    """
    plt = pyplot()
    results = list(results)
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for i, r in enumerate(results):
        tr, colour = r.traces, f'C{i}'
        s_km = np.asarray(tr['distance_m']) / 1e3
        held = s_km[:-1]                                   # powers and grade are held over each step
        axes[0].plot(s_km, np.asarray(tr['speed_mps']) * 3.6, color=colour, lw=1.0,
                     label=f'{r.controller}: {r.corrected_fuel_l_per_100km:.3f} l/100 km')
        axes[1].plot(s_km, np.asarray(tr['soc']) * 100.0, color=colour, lw=1.0)
        axes[3].plot(held, np.asarray(tr['engine_power_w']) / 1e3, color=colour, lw=0.9,
                     label=f'{r.controller} engine $P_e$')
        axes[3].plot(held, np.asarray(tr['motor_power_w']) / 1e3, color=colour, lw=0.9, ls='--',
                     label=f'{r.controller} motor $P_m$')
        if np.any(np.asarray(tr['brake_power_w']) < 0):
            axes[3].plot(held, np.asarray(tr['brake_power_w']) / 1e3, color=colour, lw=0.8, ls=':',
                         label=f'{r.controller} brake')
        if i == 0:
            axes[2].plot(held, tr['grade_percent'], color='0.3', lw=1.0)
    if results:
        axes[0].axhline(results[0].target_speed_mps * 3.6, color='0.6', lw=0.8, ls='--', label='target')
    axes[0].set_ylabel('speed (km/h)')
    axes[1].set_ylabel('SOC (%)')
    axes[2].set_ylabel('grade (%)')
    axes[3].set_ylabel('power (kW)')
    axes[3].set_xlabel('distance (km)')
    axes[0].legend(loc='best', fontsize=8)
    axes[3].legend(loc='best', fontsize=7, ncol=2)
    fig.suptitle(title or 'Closed-loop drive (fuel incl. the SOC difference)', fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
