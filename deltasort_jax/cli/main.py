"""The ``deltasort`` command line: a thin front that builds the configuration, runs
one jitted program and writes files.

Subcommands come from the modules in :data:`COMMAND_MODULES`, each with a
``register(subparsers)`` function. A ``ValueError`` from a handler is a user error:
it is printed as ``deltasort: error: ...`` and the exit code is 2. Ctrl-C prints
:data:`INTERRUPTED` and exits 130 (no file is left half-written: they are all atomic).

Order of start-up: the global options ``--devices`` and ``--plugin`` are read first,
the JAX device count is set (before anything starts JAX's backend), the plugins are
imported (their policies become choices of the subcommands), and only then is the
full parser built and the command run.
"""

from __future__ import annotations

import argparse
import os
import sys

from ..runtime.parallel import set_host_devices
from . import analysis, core, experiments, kinematics
from .plugins import load_plugin

COMMAND_MODULES = (core, kinematics, experiments, analysis)
# the one line of an interrupted command (exit code 130)
INTERRUPTED = "deltasort: interrupted; finished chunks are kept"


def _default_devices() -> int:
    env = os.environ.get("DELTASORT_DEVICES")
    if env:
        try:
            return int(env)
        except ValueError as exc:
            raise ValueError(f"DELTASORT_DEVICES must be an integer in [1, 256], got {env!r}") from exc
    return max(1, min(os.cpu_count() or 1, 8))


def add_global_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--devices", type=int, default=None,
        help="JAX CPU host devices to shard batches over (default: the number of cores, "
             "at most 8, or $DELTASORT_DEVICES); ignored on GPU hosts",
    )
    parser.add_argument(
        "--plugin", action="append", default=[], metavar="FILE.py",
        help="import FILE.py first (it may register policies with deltasort_jax.register_policy); "
             "repeatable",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="deltasort",
        description="Vectorized experiments on Delta-robot conveyor sorting (Zhang et al. 2018).",
    )
    add_global_args(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in COMMAND_MODULES:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    pre = argparse.ArgumentParser(add_help=False)
    add_global_args(pre)
    known, _ = pre.parse_known_args(argv)
    try:
        devices = known.devices if known.devices is not None else _default_devices()
        if devices < 1:
            raise ValueError(f"--devices must be >= 1, got {devices}")
        set_host_devices(devices)
        for path in known.plugin:
            load_plugin(path)
    except ValueError as exc:
        print(f"deltasort: error: {exc}", file=sys.stderr)
        return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ValueError as exc:
        print(f"deltasort: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: every file is written atomically, sweep chunks as they finish
        print(INTERRUPTED, file=sys.stderr)
        return 130
    except BrokenPipeError:  # `deltasort scene | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail too
        return 141


if __name__ == "__main__":
    raise SystemExit(main())
