"""Thin wrapper: ``python experiments/table4.py [options]`` = ``deltasort table4 [options]``.

All the work is in the package (deltasort_jax.studies.table4 / deltasort_jax.report.render); see
``deltasort table4 --help``. Global options (e.g. ``--devices 2``) go through the
DELTASORT_DEVICES environment variable here.
"""

from __future__ import annotations

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["table4", *sys.argv[1:]]))
