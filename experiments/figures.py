"""Thin script: the figures experiment, same as `deltasort figures`.

    python experiments/figures.py [--quick] [--seed 0] [--out results] [...]

All options are those of `deltasort figures --help`.
"""

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main(["figures", *sys.argv[1:]]))
