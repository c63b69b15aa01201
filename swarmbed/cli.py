"""The `swarmbed` command line: one verb per job, each a module with `add_arguments` and `run`.

Verbs import their module only when called, so `swarmbed agent` starts without loading
matplotlib or rerun, and a broken verb cannot break the others.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys

from swarmbed.core.errors import UserError

# verb -> (module, one-line help)
VERBS: dict[str, tuple[str, str]] = {
    "run": (
        "swarmbed.tools.launcher",
        "run a scenario locally as OS processes (router, world, radio, recorder, N agents)",
    ),
    "report": ("swarmbed.tools.report", "metrics and plots of a run folder or a folder of trials"),
    "replay": ("swarmbed.tools.replay", "turn a run's MCAP log into a Rerun recording (or open the viewer)"),
    "bench": ("swarmbed.tools.bench", "the scaling benchmark: real-time factor, latency, CPU and memory against N"),
    "scenario": ("swarmbed.tools.floorplan", "generate scenarios: office floors drawn from a seed"),
    "deploy": ("swarmbed.tools.deploy.cli", "container image, compose files and cluster manifests"),
    "fault": ("swarmbed.tools.faults", "inject a fault into a live run"),
    "router": ("swarmbed.tools.router", "the Zenoh router of a run, with authentication and the access-control list"),
    "world": ("swarmbed.world.process", "the world server: physics, sensors, clock; the only ground truth"),
    "radio": ("swarmbed.radio.process", "the radio emulator: decides who hears each packet"),
    "agent": ("swarmbed.agent.process", "one robot: its own asyncio process, only its own sensors and radio"),
    "record": ("swarmbed.tools.recorder", "the recorder: writes every message of a run to OUT/run.mcap"),
}

# What a user can fix: cli.main prints these as `swarmbed VERB: error: ...` and exits 2;
# anything else is a bug and keeps its traceback (schema.ConfigError is a UserError).
USER_ERRORS = (UserError, FileNotFoundError)

EPILOG = """examples:
  swarmbed run paper_corridor --out runs/corridor
  swarmbed run paper_corridor --trials 15 --out runs/paper
  swarmbed report runs/paper
  swarmbed replay runs/corridor/run.mcap -o runs/corridor/run.rrd
  swarmbed bench --robots 10,50,100 --clock lockstep --duration 10 --json runs/bench.json
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarmbed",
        description="Distributed emulation testbed for swarms of indoor flying robots "
        "(Stirling et al., ICRA 2012): one OS process per robot over Eclipse Zenoh.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for verb, (_module, help_text) in VERBS.items():
        sub.add_parser(verb, help=help_text, add_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0
    verb = argv[0]
    if verb not in VERBS:
        parser.error(f"unknown verb {verb!r} (choose from {', '.join(VERBS)})")
    module_name, help_text = VERBS[verb]
    module = importlib.import_module(module_name)
    vp = argparse.ArgumentParser(
        prog=f"swarmbed {verb}",
        description=(module.__doc__ or help_text).strip().split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=getattr(module, "EPILOG", None),
    )
    module.add_arguments(vp)
    args = vp.parse_args(argv[1:])
    try:
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except USER_ERRORS as exc:  # bad input: one line and 2, as argparse does for a bad option
        print(f"swarmbed {verb}: error: {_user_message(exc)}", file=sys.stderr)
        return 2


def _user_message(exc: BaseException) -> str:
    """The message of a user error; for an OSError raised by open() ("[Errno 2] No such
    file or directory: 'x'"), which file and what is wrong with it, without the errno."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror[:1].lower()}{exc.strerror[1:]}"
    return str(exc)


def process_main() -> int:
    """`python -m swarmbed.cli VERB`, as the launcher starts every process of a run: `main`, and
    then a stop signal ignored. The launcher sends its SIGTERM to whatever is still alive as
    the run ends; one that lands while a finished process's interpreter is exiting would turn
    a clean end into death by SIGTERM (-15) in the summary's exit codes."""
    rc = main()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, signal.SIG_IGN)
    return rc


if __name__ == "__main__":
    sys.exit(process_main())
