"""Calibrate a real cell from recorded data: detections, every solver, consensus, intervals.

    python calibrate.py --manifest recording.yaml --out calib/
    python calibrate.py --manifest path/to/industrial_calibration_folder --out calib/
    python calibrate.py --manifest ~/.ros2/easy_handeye2/calibrations/NAME.samples --out calib/

A thin script over ``squeeze_jax.cli.calibrate`` (installed as ``squeeze-calibrate``);
``--help`` lists every flag. Exit codes: 0 written, 2 bad files or arguments, 3 refused by
the plausibility gate (only ``refused.json`` written).
"""

from __future__ import annotations

import sys

from squeeze_jax.cli.calibrate import main

__all__ = ["main"]

if __name__ == "__main__":
    sys.exit(main())
