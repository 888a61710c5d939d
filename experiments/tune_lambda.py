"""Thin script: the lambda (grid + optax tuner) experiment, same as `deltasort tune-lambda`.

    python experiments/tune_lambda.py [--quick] [--seed 0] [--out results] [...]

All options are those of `deltasort tune-lambda --help`.
"""

import sys

from deltasort_jax.cli.main import main

if __name__ == "__main__":
    raise SystemExit(main(["tune-lambda", *sys.argv[1:]]))
