"""The package's shared vocabularies as enums (this module imports nothing of the package).

Each is a :class:`enum.StrEnum`, so a member is its own wire name: it compares equal to, and prints as, the
string that the command line, the node's parameters and the JSON replies use (``Mode.FREE == 'free'``).
Decide on members (``mode is Mode.FIXED``), never on message text.
"""

import enum


class Mode(enum.StrEnum):
    """The paper's two problems (Section IV)."""

    FREE = 'free'      # the speed may vary: the mean speed over the horizon is the target (Speed-PnG)
    FIXED = 'fixed'    # the speed is the target at every instant (SOC-PnG)


class Strategy(enum.StrEnum):
    """What an optimal plan does (Section IV; see ``Plan.strategy`` for the thresholds)."""

    SPEED_PNG = 'speed_png'    # the speed pulses and glides
    SOC_PNG = 'soc_png'        # the speed holds, the SOC pulses
    CS = 'cs'                  # constant speed, constant SOC
    HOLD = 'hold'              # closed loop: cruise-control powers (the hold candidate)
