"""Thin script: the calibration search of the open scene parameters experiment, same as `deltasort calibrate`.

    python experiments/calibration_search.py [--quick] [--seed 0] [--out results] [...]

All options are those of `deltasort calibrate --help`.
"""

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main(["calibrate", *sys.argv[1:]]))
