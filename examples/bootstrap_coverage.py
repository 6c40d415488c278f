"""How often calibrate.py's 95 % bootstrap intervals hold the truth, on simulated recordings.

    python examples/bootstrap_coverage.py            # 200 recordings, about 12 min on 2 cores

Each recording has 20 poses with 0.5 mm / 0.05 deg noise on the target poses
(``squeeze_jax.testing.simulated_recording``, seeds 1000..1199). For each one,
``calibrate_recording`` runs (all solvers, consensus, 200 bootstrap resamples), and the
script counts how often the true camera position lies inside the interval, per axis.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from squeeze_jax.recorded.calibrate import calibrate_recording
from squeeze_jax.testing import simulated_recording


def main(n: int = 200) -> None:
    t0, cover, drops = time.time(), [], 0
    for r in range(n):
        T_R_E, T_C_M, T_R_C, _ = simulated_recording(np.random.default_rng(1000 + r))
        c = calibrate_recording(T_R_E, T_C_M, bootstrap=200, seed=r)
        drops += len(c.dropped)
        lo, hi = np.array(c.intervals["t_m"]).T
        cover.append((lo <= T_R_C[:3, 3]) & (T_R_C[:3, 3] <= hi))
    cover = np.array(cover)
    print(f"{n} recordings in {time.time() - t0:.0f} s; samples dropped: {drops}")
    print(
        f"coverage of the 95 % interval, x y z: {np.round(cover.mean(0), 3).tolist()}; "
        f"all three at once: {cover.all(1).mean():.3f}"
    )


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
