"""The ``deltasort`` command line: a thin front that builds the configuration, runs
one jitted program and writes files.

Subcommands come from the modules in :data:`COMMAND_MODULES`, each with a
``register(subparsers)`` function. A ``ValueError`` from a handler is a user error:
it is printed as ``deltasort: error: ...`` and the exit code is 2.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys

COMMAND_MODULES = (
    "deltasort_jax.cli.core",
    "deltasort_jax.cli.kinematics",
    "deltasort_jax.cli.experiments",
    "deltasort_jax.cli.analysis",
)


def _default_devices() -> int:
    env = os.environ.get("DELTASORT_DEVICES")
    if env:
        return int(env)
    return max(1, min(os.cpu_count() or 1, 8))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="deltasort",
        description="Vectorized experiments on Delta-robot conveyor sorting (Zhang et al. 2018).",
    )
    parser.add_argument(
        "--devices", type=int, default=None,
        help="JAX CPU host devices to shard batches over (default: the number of cores, "
             "at most 8, or $DELTASORT_DEVICES); ignored on GPU hosts",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:
            continue
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from ..runtime.parallel import set_host_devices

    devices = args.devices if args.devices is not None else _default_devices()
    if devices < 1:
        parser.error(f"--devices must be >= 1, got {devices}")
    set_host_devices(devices)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"deltasort: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
