"""What became of one measurement update (esekf.kernel.update.measure's outcome).

Apart from the compiled kernel so that reading an aiding stream's outcomes from a run
(esekf.run) needs no numba.
"""

from __future__ import annotations

__all__ = ["BAD", "FORCED", "GATED", "USED"]

BAD = 0  # S not positive definite: nothing done
GATED = 1  # rejected by the gate
USED = 2
FORCED = 3  # used although gated: it had been gated for the timeout
