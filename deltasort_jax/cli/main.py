"""The ``deltasort`` command line: a thin front that builds the configuration, runs
one jitted program and writes files.

Subcommands come from the modules in :data:`COMMAND_MODULES`, each with a
``register(subparsers)`` function. A ``ValueError`` from a handler is a user error:
it is printed as ``deltasort: error: ...`` and the exit code is 2. Ctrl-C prints
:data:`INTERRUPTED` and exits 130 (no file is left half-written: they are all atomic).

Order of start-up: the global options ``--devices``, ``--plugin`` and the
multi-process ones (``--coordinator``, ``--num-processes``, ``--process-id``,
``--distributed``, or their ``DELTASORT_*`` variables) are read and checked first, the
JAX device count is set and ``jax.distributed`` started (before anything starts JAX's
backend; :mod:`deltasort_jax.runtime.distributed`), the plugins are imported (their
policies become choices of the subcommands), and only then is the full parser built
and the command run. A run that loses one of its processes prints one
``deltasort: error: ...`` line and exits with 1 (:data:`~deltasort_jax.runtime.distributed.EXIT_LOST`).
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback

from ..runtime import distributed
from ..runtime.parallel import concurrent_workers, set_host_devices
from . import analysis, animate, core, experiments, frontend, kinematics, line
from .plugins import load_plugin

COMMAND_MODULES = (core, frontend, kinematics, experiments, analysis, line, animate)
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


def _quiet() -> None:
    """A process other than 0 of a multi-process run prints nothing on stdout (process 0
    prints the results, as it alone writes the files); errors still go to stderr."""
    sys.stdout.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)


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
    cluster = parser.add_argument_group(
        "several processes (jax.distributed; every process gets the same command and --out)")
    cluster.add_argument(
        "--coordinator", default=None, metavar="HOST:PORT",
        help=f"address of process 0, which serves the run's coordination (or ${distributed.ENV_COORDINATOR})",
    )
    cluster.add_argument(
        "--num-processes", default=None, metavar="N",
        help=f"number of processes of the run, >= 1 (or ${distributed.ENV_NUM_PROCESSES})",
    )
    cluster.add_argument(
        "--process-id", default=None, metavar="I",
        help=f"this process, in [0, N) (or ${distributed.ENV_PROCESS_ID})",
    )
    cluster.add_argument(
        "--distributed", default=None, metavar="auto",
        help="'auto': jax.distributed.initialize() reads the cluster's environment (SLURM, Open MPI, ...) "
             f"(or ${distributed.ENV_DISTRIBUTED}=auto)",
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
        # every multi-process option is checked before JAX starts anything
        spec = distributed.cluster_spec(known.coordinator, known.num_processes, known.process_id,
                                        known.distributed)
        concurrent_workers()  # DELTASORT_JOBS, checked before anything runs
        set_host_devices(devices)
        if distributed.initialize(spec) and not distributed.is_writer():
            _quiet()
        for path in known.plugin:
            load_plugin(path)
    except ValueError as exc:
        print(f"deltasort: error: {exc}", file=sys.stderr)
        distributed.finish(ok=False)
        if distributed.is_multiprocess():
            distributed.exit_now(2)
        return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    failed, code = True, 1  # the others of a multi-process run stop too when this process fails
    try:
        code = int(args.func(args) or 0)
        failed = False
    except ValueError as exc:
        print(f"deltasort: error: {exc}", file=sys.stderr)
        code = 2
    except distributed.PeerLostError as exc:  # a process of the run died: stop now, in bounded time
        distributed.abort(str(exc))
    except KeyboardInterrupt:  # Ctrl-C: every file is written atomically, sweep chunks as they finish
        print(INTERRUPTED, file=sys.stderr)
        code = 130
    except BrokenPipeError:  # `deltasort scene | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush does not fail too
        code = 141
    except Exception:
        if not distributed.is_multiprocess():
            raise
        traceback.print_exc()  # a bug: shown, then the run stops like any failure
    finally:
        distributed.finish(ok=not failed)  # tell the other processes (no-op alone)
    if failed and distributed.is_multiprocess():
        distributed.exit_now(code)  # not JAX's shutdown barrier: it would wait for the others, then abort
    return code


if __name__ == "__main__":
    raise SystemExit(main())
