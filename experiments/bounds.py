"""Thin script: the optimal / lower bounds experiment, same as `deltasort bound`.

    python experiments/bounds.py [--quick] [--seed 0] [--out results] [...]

All options are those of `deltasort bound --help`.
"""

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main(["bound", *sys.argv[1:]]))
