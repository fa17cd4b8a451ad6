"""The settings of the study: its grids (quick or full), its fixed cases and the names of its figures."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

FIG4_KMH = (20, 60, 120)            # Fig. 4: free-speed profiles at these speeds
FIG6_KMH = (20, 40, 60)             # Fig. 6: fixed-speed profiles at these speeds
FIXED_12KW_W = 12000.0              # Fig. 7(b): SOC-PnG pinned at 12 kW (the paper's "about 12 kW")
BREAK_EVEN_DEFINITION = 'lowest speed above the saving region where eta_F <= 1e-3 %'
FIGURE_FILES = {
    'fig2b': 'fig02b_engine_efficiency.png', 'fig3': 'fig03_motor_map.png', 'fig4': 'fig04_free_profiles.png',
    'fig5': 'fig05_speed_png_sweep.png', 'fig6': 'fig06_fixed_profiles.png', 'fig7': 'fig07_soc_png_sweep.png',
    'fig8': 'fig08_speed_vs_soc_png.png', 'fig9': 'fig09_mechanism.png', 'fig10': 'fig10_rule_maps.png',
    'fig11': 'fig11_rule_a_minus_b.png',
}
DATA_FILE = 'figures_data.json'
# the figures whose data is complete before Fig. 10's (compute_study's while_waiting): drawn while it is solved
EARLY_FIGURES = tuple(key for key in FIGURE_FILES if key not in ('fig10', 'fig11'))


def _kmh_range(lo: int, hi: int, step: int) -> tuple:
    return tuple(range(lo, hi + 1, step))


@dataclass(frozen=True)
class StudyGrids:
    """Sweep grids (km/h, m/s^2) and the break-even bisection tolerance (km/h) of one run of the study."""

    free_speeds_kmh: tuple          # Fig. 5, Speed-PnG (free mode)
    fixed_speeds_kmh: tuple         # Fig. 7, SOC-PnG (fixed mode)
    variant_speeds_kmh: tuple       # Fig. 7(b), SOC-PnG pinned at the sweet spot and at 12 kW
    ideal_speeds_kmh: tuple         # Fig. 8, SOC-PnG with ideal battery and motor
    rule_speeds_kmh: tuple          # Figs. 10-11, Rules A and B
    rule_accels_mps2: tuple         # Figs. 10-11, acceleration caps in the pulse
    break_even_xtol_kmh: float      # bisection tolerance of every break-even speed
    mechanism_speeds_kmh: tuple     # Fig. 9, the semi-analytic mechanism curves

    @classmethod
    def full(cls) -> 'StudyGrids':
        """The grids of the figures in docs/ (about half a minute on 2 cores)."""
        return cls(free_speeds_kmh=_kmh_range(10, 140, 5), fixed_speeds_kmh=_kmh_range(10, 140, 5),
                   variant_speeds_kmh=_kmh_range(10, 140, 5), ideal_speeds_kmh=_kmh_range(10, 140, 5),
                   rule_speeds_kmh=_kmh_range(20, 100, 10),
                   rule_accels_mps2=(0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0),
                   break_even_xtol_kmh=0.02,
                   mechanism_speeds_kmh=tuple(np.round(np.arange(5.0, 140.01, 0.5), 3).tolist()))

    @classmethod
    def quick(cls) -> 'StudyGrids':
        """Coarse grids that keep every stage of the study real and fit in a test (~20 s on 2 cores)."""
        return cls(free_speeds_kmh=(20, 60, 100, 110), fixed_speeds_kmh=(20, 40, 60),
                   variant_speeds_kmh=(20, 40, 60), ideal_speeds_kmh=(20, 60), rule_speeds_kmh=(20, 60),
                   rule_accels_mps2=(0.05, 0.5, 3.0), break_even_xtol_kmh=0.5,
                   mechanism_speeds_kmh=tuple(np.round(np.arange(5.0, 140.01, 2.5), 3).tolist()))

    def to_dict(self) -> dict:
        """The grids as written under ``settings.grids`` of figures_data.json (lists of numbers)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
