"""`edge-ttc`: thin command line. Each subcommand lives in the package of its pipeline stage, in
a module named ``cli_<command>.py`` (``edge_ttc/runtime/cli_run.py`` is ``edge-ttc run``).

A subcommand module defines ``HELP`` (one line), ``configure(parser)`` (adds its arguments) and
``run(args) -> int`` (does the work, returns the exit status). Modules keep heavy imports inside
``run`` so that ``edge-ttc --help`` stays fast and the edge path never pulls in torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from edge_ttc import __version__
from edge_ttc.errors import USER_ERRORS

# name -> module. Order is the order of --help: the pipeline's story, input to output.
COMMANDS: dict[str, str] = {
    "info": "edge_ttc.events.cli_info",
    "simulate": "edge_ttc.sim.cli_simulate",
    "show": "edge_ttc.sim.cli_show",
    "mocap": "edge_ttc.rig.cli_mocap",
    "calibrate": "edge_ttc.rig.cli_calibrate",
    "recording": "edge_ttc.rig.cli_recording",
    "filterbank": "edge_ttc.filterbank.cli_filterbank",
    "dataset": "edge_ttc.cli_dataset",
    "train": "edge_ttc.train.cli_train",
    "eval": "edge_ttc.train.cli_eval",
    "ablate": "edge_ttc.train.cli_ablate",
    "robustness": "edge_ttc.train.cli_robustness",
    "export": "export.cli_export",
    "run": "edge_ttc.runtime.cli_run",
    "profile": "edge_ttc.runtime.cli_profile",
    "demo": "edge_ttc.runtime.cli_demo",
    "listen": "firmware_bridge.cli_listen",
    "bench": "edge_ttc.cli_bench",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="edge-ttc",
        description="Time to collision and impact point from a Dynamic Vision Sensor: "
        "event decoding, exponential filterbank, CNN, Bayesian smoother, serial alerts.",
    )
    parser.add_argument("--version", action="version", version=f"edge-ttc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except USER_ERRORS as exc:
        print(f"edge-ttc {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"edge-ttc {args.command}: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print(f"edge-ttc {args.command}: error: out of memory (a setting too large?)",
              file=sys.stderr)
        return 2
    except BrokenPipeError:
        # `edge-ttc ... | head` is normal use, not a failure.
        return 0
    except OSError as exc:  # a path the user named cannot be read or written
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"edge-ttc {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
