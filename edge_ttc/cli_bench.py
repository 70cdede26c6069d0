"""`edge-ttc bench NAME`: the project's benchmarks, all of them here (each module sits beside the
code it measures), each printing its figures (``--json``: one JSON object). Figures are ratios
against a baseline measured in the same run where one exists.

A benchmark is a module with ``HELP``, ``configure(parser)`` and ``run(args) -> dict``; add one
by adding a line to ``BENCHMARKS``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys

HELP = "run a benchmark (filterbank, ...) and print its figures"

# name -> module
BENCHMARKS: dict[str, str] = {
    "decode": "edge_ttc.events.bench",
    "filterbank": "edge_ttc.filterbank.bench",
    "inference": "export.bench",
    "sim": "edge_ttc.sim.bench",
    "dataset": "edge_ttc.bench_dataset",
    "serial": "firmware_bridge.bench",
}


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, module_name in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        p.add_argument("--json", action="store_true", help="print one JSON object")
        module.configure(p)
        p.set_defaults(_bench=module.run)


def machine() -> dict:
    import os

    import numba
    import numpy

    return {"python": platform.python_version(), "machine": platform.machine(),
            "cpus": os.cpu_count(), "numpy": numpy.__version__, "numba": numba.__version__}


def run(args) -> int:
    from edge_ttc.runtime.realtime import cpu_probe_s, cpu_times, steal_pct

    # The phase of a shared VM, before and after: a ratio is measured within one run, but
    # the absolute rates beside it mean little without it.
    probe, ticks = cpu_probe_s(), cpu_times()
    figures = args._bench(args)
    phase = {"cpu_probe_s": probe, "cpu_steal_pct": steal_pct(ticks, cpu_times()),
             "cpu_probe_after_s": cpu_probe_s()}
    # a benchmark's own machine facts (the load it ran under) join the common ones
    result = {"benchmark": args.benchmark, **figures,
              "machine": {**machine(), **phase, **figures.get("machine", {})}}
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key}: {json.dumps(value)}", file=sys.stdout)
    return 0
