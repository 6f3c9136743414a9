"""How much work this machine can hold: the Monte Carlo trial limit from free memory.

Monte Carlo keeps every trial's end point (3 float64) and orientation error (3 float64) to
sort them for the coverage intervals (JCGM 101 7.7), plus sorting and statistics
temporaries: a peak near 65 bytes per trial measured with ``tracemalloc`` at 8e5 trials
(``augur analyze --method mc`` and ``--validate`` alike). ``MC_BYTES_PER_TRIAL`` doubles it
for the copies numpy makes in between and for the rest of the process.
"""

from __future__ import annotations

import os
from pathlib import Path

MC_BYTES_PER_TRIAL = 128
# Leave the operating system and other programs a quarter of what is free.
USABLE_SHARE = 0.75


def available_memory_bytes() -> int | None:
    """Return the memory available to new allocations (Linux ``MemAvailable``), or None."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def max_monte_carlo_trials(available_bytes: int | None = None) -> int | None:
    """Return the most Monte Carlo trials the free memory holds, None when it is unknown."""
    free = available_memory_bytes() if available_bytes is None else available_bytes
    if free is None:
        return None
    return int(free * USABLE_SHARE) // MC_BYTES_PER_TRIAL


def check_monte_carlo_trials(trials: int, flag: str = "--samples") -> int:
    """Return ``trials`` if the machine's memory holds them, else raise ValueError saying how
    many it does."""
    limit = max_monte_carlo_trials()
    if limit is not None and trials > limit:
        raise ValueError(
            f"{flag} {trials} needs about {trials * MC_BYTES_PER_TRIAL / 1e9:.3g} GB; this "
            f"machine's free memory holds at most {limit} trials ({flag} {limit})"
        )
    return trials
