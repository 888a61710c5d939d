"""Thin wrapper: ``python experiments/matching_speed.py [options]`` = ``deltasort matching-speed [options]``.

All the work is in the package (deltasort_jax.studies.matching_speed / deltasort_jax.report.render); see
``deltasort matching-speed --help``. Global options (e.g. ``--devices 2``) go through the
DELTASORT_DEVICES environment variable here.
"""

from __future__ import annotations

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["matching-speed", *sys.argv[1:]]))
