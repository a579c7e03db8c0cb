"""The closing lines every benchmark prints: its table, its verdicts, time and load."""

from __future__ import annotations

import os
import time


def finish(lines: list[str], verdict: list[str], t_start: float) -> None:
    """Print the table ``lines``, the ``verdict`` lines, the run time and the load average.

    The load goes last because the machine is shared: the ratios in the
    table are per problem in one process, the absolute times are not.
    """
    print("\n".join(lines))
    print()
    print("\n".join(verdict))
    print(
        f"total {time.perf_counter() - t_start:.1f} s; load average at the end (1/5/15 min): "
        + " ".join(f"{x:.2f}" for x in os.getloadavg())
    )
