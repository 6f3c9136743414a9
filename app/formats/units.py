"""Unit factors between the units people read and type (deg, mm, um) and SI (rad, m).

Inside, everything is SI; these convert at the edges (controls, flags, files, text). The
only copies in app/: import them, never write 1e6 for a unit again.
"""

from __future__ import annotations

import math

DEG_TO_RAD = math.pi / 180.0
RAD_TO_DEG = 180.0 / math.pi
MM_TO_M = 1e-3
UM_TO_M = 1e-6
M_TO_MM = 1e3
M_TO_UM = 1e6
RAD_TO_URAD = 1e6
S_TO_MS = 1e3
