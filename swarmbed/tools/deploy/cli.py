"""`swarmbed deploy`: the same run in containers — one image, a compose file, a Swarm stack, cluster manifests.

The command line of the steps (image, compose, up, manifests, stack). The manifests'
module (jsonschema) and the stack's (Zenoh) are imported by their step alone, so
`deploy compose` needs no jsonschema and `deploy manifests` starts no Zenoh.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from swarmbed.core.scenario import Scenario, load
from swarmbed.core.schema import ConfigError
from swarmbed.tools import rundir
from swarmbed.tools.deploy import compose, files, image
from swarmbed.tools.deploy.host import DeployError, cache_root, image_tag
from swarmbed.tools.deploy.image import DEFAULT_BASE

EPILOG = """examples:
  swarmbed deploy image                                  # build swarmbed:<version> (cold: minutes; warm: seconds)
  swarmbed deploy image --with ./my_controllers          # the same, with a controller folder in it
  swarmbed deploy image --base-image python:3.11-slim    # where a registry is reachable
  swarmbed deploy image --context-only DIR               # only the build context, to build elsewhere
  swarmbed deploy compose paper_corridor -o runs/corridor-docker/compose.yaml --out runs/corridor-docker
  docker compose -f runs/corridor-docker/compose.yaml up --abort-on-container-exit --exit-code-from world
  swarmbed deploy up runs/corridor-docker/compose.yaml   # the same, but robots may be killed on purpose
  swarmbed deploy compose hall --controller-path ./my_controllers --out runs/hall-docker
  swarmbed deploy manifests office --robots 20 --zones 2 -o runs/k8s
  swarmbed deploy stack hall --robots 12 --zones 2 -o runs/hall-swarm --up   # on Docker Swarm mode
"""


def _scenario_args(p) -> None:
    p.add_argument("scenario", help="a scenario file, or the name of a shipped one (scenarios/*.toml)")
    p.add_argument("--robots", type=int, default=None, help="robots in all (explorers fill up)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="simulated seconds")
    p.add_argument("--zones", type=int, default=1, help="routers (one per host); robots split between them")
    p.add_argument("--image", default=None, help="image to run (default swarmbed:<version>)")
    p.add_argument("--run-name", default=None, help="the run's name (default: random)")


def _controller_path_arg(p) -> None:
    p.add_argument(
        "--controller-path",
        action="append",
        default=[],
        metavar="DIR",
        help="a folder of controller modules, mounted read-only in the robots' containers and put on "
        "their SWARMBED_CONTROLLER_PATH (repeatable)",
    )


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    img = sub.add_parser("image", help="build the swarmbed image here, from Debian packages and cached wheels")
    img.add_argument("--tag", default=None, help="default swarmbed:<version>")
    img.add_argument(
        "--base-image",
        default=None,
        help=f"a registry image to start from (e.g. {DEFAULT_BASE}); default: make one with mmdebstrap",
    )
    img.add_argument("--mirror", default=None, help="Debian mirror for mmdebstrap (default: this machine's apt source)")
    img.add_argument("--cache", default=None, help="cache folder (default ~/.cache/swarmbed or $SWARMBED_CACHE)")
    img.add_argument(
        "--source",
        default=None,
        help="the source checkout to build (default: the one swarmbed runs from; installed from a "
        "wheel, the installed files)",
    )
    img.add_argument(
        "--with",
        dest="with_dirs",
        action="append",
        default=[],
        metavar="DIR",
        help="copy this folder of controller modules into the image, at /opt/swarmbed/controllers/"
        "<name>, and put it on SWARMBED_CONTROLLER_PATH (repeatable)",
    )
    img.add_argument(
        "--context-only",
        metavar="DIR",
        default=None,
        help="only write the build context (Dockerfile, requirements, wheels) to DIR",
    )
    comp = sub.add_parser("compose", help="write a run folder and its compose file")
    _scenario_args(comp)
    comp.add_argument("-o", "--output", default=None, help="the compose file (default OUT/compose.yaml)")
    comp.add_argument("--out", default=None, help="the run folder (default runs/<scenario>-docker)")
    comp.add_argument("--no-publish", action="store_true", help="do not publish the router on 127.0.0.1")
    _controller_path_arg(comp)
    up = sub.add_parser("up", help="run a compose file to the end (robots may be killed on purpose)")
    up.add_argument("compose_file")
    up.add_argument("--timeout", type=float, default=600.0, metavar="SECONDS")
    man = sub.add_parser("manifests", help="write Kubernetes manifests for a multi-host run")
    _scenario_args(man)
    man.add_argument("-o", "--output", required=True, help="folder for swarmbed.yaml, secrets.yaml and run/")
    man.add_argument("--namespace", default="swarmbed")
    man.add_argument("--storage-class", default=None)
    st = sub.add_parser(
        "stack",
        help="write a stack file for Docker Swarm mode (--up: run it to its end)",
        description="SCENARIO → OUT/stack.yaml (and the run folder OUT); with --up, also deploy "
        "it and carry the run to its end. `--up OUT/stack.yaml` runs a file written before.",
    )
    _scenario_args(st)  # SCENARIO: with --up, a stack file written before (DIR/stack.yaml) too
    st.add_argument(
        "-o", "--output", default=None, help="the run folder, which gets stack.yaml (default runs/<scenario>-swarm)"
    )
    st.add_argument(
        "--nodes",
        default=None,
        metavar="HOST,...",
        help="the swarm node (host name) of each zone; zone 0's also runs world, radio and recorder "
        "(default: this machine for every zone)",
    )
    st.add_argument(
        "--up",
        action="store_true",
        help="deploy it, follow the run to its end, collect the run folder, remove the stack "
        "(a swarm is made for it if none is there, and left again)",
    )
    st.add_argument("--timeout", type=float, default=None, metavar="SECONDS", help="for the run (--up)")
    _controller_path_arg(st)


def _scenario(args) -> Scenario:
    """The scenario with the command line applied, as `swarmbed run` applies it.

    Not `launcher.resolve`: that module brings Zenoh in, and writing files needs none.
    """
    sc = load(args.scenario)
    if args.robots is not None:
        sc = sc.with_robot_count(args.robots)
    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration {args.duration}: expected > 0")
    changes = {"seed": args.seed, "clock": args.clock, "duration_s": args.duration}
    return sc.replace(**{k: v for k, v in changes.items() if v is not None})


def run(args) -> int:
    try:
        return STEPS[args.what](args)
    except DeployError as exc:
        print(f"swarmbed deploy {args.what}: error: {exc}", file=sys.stderr)
        return 1


def _image(args) -> int:
    cache = Path(args.cache) if args.cache else cache_root()
    source = Path(args.source).resolve() if args.source else None
    if args.context_only:
        ctx = image.write_context(Path(args.context_only), cache, source, args.with_dirs)
        print(f"build context in {ctx}: docker build --build-arg BASE_IMAGE={DEFAULT_BASE} -t {image_tag()} {ctx}")
        return 0
    tag, times = image.build_image(
        tag=args.tag,
        base_image=args.base_image,
        cache=cache,
        mirror=args.mirror,
        source=source,
        with_dirs=args.with_dirs,
    )
    steps = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in times.items())
    print(f"{tag} built ({steps})")
    return 0


def _compose(args) -> int:
    sc = _scenario(args)
    out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-docker"
    rd, path = compose.write_compose(
        sc,
        out,
        args.output,
        run_name=args.run_name,
        image=args.image,
        zones=args.zones,
        publish_router=not args.no_publish,
        controller_paths=args.controller_path,
    )
    print(f"{path}: run {rd.run}, {len(sc.robot_ids)} robots, {args.zones} zone(s); run folder {rd.path}")
    print(
        f"  docker compose -p {compose.compose_project(rd.run)} -f {path} up --abort-on-container-exit "
        "--exit-code-from world"
    )
    return 0


def _up(args) -> int:
    if not Path(args.compose_file).is_file():
        raise FileNotFoundError(
            f"{args.compose_file}: no such compose file (write one with "
            "`swarmbed deploy compose SCENARIO --out DIR`: DIR/compose.yaml)"
        )
    code = compose.run_compose(args.compose_file, None, args.timeout)
    print(f"world server exited {code}")
    return code


def _manifests(args) -> int:
    from swarmbed.tools.deploy import kubernetes

    sc = _scenario(args)
    paths = kubernetes.write_manifests(
        sc,
        args.output,
        run_name=args.run_name,
        image=args.image,
        zones=args.zones,
        namespace=args.namespace,
        storage_class=args.storage_class,
    )
    print("wrote " + ", ".join(str(p) for p in paths) + "; label each host: kubectl label node NODE swarmbed.io/zone=Z")
    return 0


# what `deploy stack SCENARIO` writes into the stack file, so `--up FILE` cannot change it
_STACK_FILE_FIXES = {
    "--robots": "robots",
    "--seed": "seed",
    "--clock": "clock",
    "--duration": "duration",
    "--zones": "zones",
    "--image": "image",
    "--run-name": "run_name",
    "--nodes": "nodes",
    "--controller-path": "controller_path",
}


def _stack(args) -> int:
    from swarmbed.tools.deploy import stack

    t0 = time.monotonic()
    if args.scenario and args.scenario.endswith((".yaml", ".yml")) and Path(args.scenario).is_file():
        if not args.up:
            raise DeployError(f"{args.scenario} is a stack file: add --up to run it")
        given = [
            flag
            for flag, v in _STACK_FILE_FIXES.items()
            if getattr(args, v) != {"zones": 1, "controller_path": []}.get(v)
        ]
        if given:
            raise DeployError(
                f"{args.scenario} is a stack file, written with its scenario, zones, image and folders: "
                f"{', '.join(given)} would be ignored (write a new one: swarmbed deploy stack SCENARIO ...)"
            )
        spec = files.load_yaml(Path(args.scenario).read_text())
        rd = rundir.open_run(spec["x-swarmbed"]["run_dir"])
        return stack.finish(load(rd.scenario), rd, Path(args.scenario), t0, args.timeout)
    if not args.scenario:
        raise DeployError("name a scenario (or, with --up, a stack file)")
    sc = _scenario(args)
    out = Path(args.output) if args.output else Path("runs") / f"{sc.name}-swarm"
    nodes = args.nodes.split(",") if args.nodes else None
    rd, path = stack.write_stack(
        sc,
        out,
        run_name=args.run_name,
        image=args.image,
        zones=args.zones,
        nodes=nodes,
        controller_paths=args.controller_path,
    )
    print(f"{path}: run {rd.run}, {len(sc.robot_ids)} robots, {args.zones} zone(s); run folder {rd.path}")
    if not args.up:
        print(
            f"  docker stack deploy --resolve-image never -c {path} {stack.stack_name(rd.run)}"
            f"   # or: swarmbed deploy stack --up {path}"
        )
        return 0
    return stack.finish(sc, rd, path, t0, args.timeout)


STEPS = {"image": _image, "compose": _compose, "up": _up, "manifests": _manifests, "stack": _stack}
