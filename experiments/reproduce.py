"""Thin wrapper: ``python experiments/reproduce.py [options]`` = ``deltasort reproduce [options]``.

All the work is in the package (deltasort_jax.studies.reproduce / deltasort_jax.report.render); see
``deltasort reproduce --help``. Global options (e.g. ``--devices 2``) go through the
DELTASORT_DEVICES environment variable here.
"""

from __future__ import annotations

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
