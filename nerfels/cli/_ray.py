"""The ``--ray`` flags shared by ``eval`` and ``train-many`` (not a subcommand: the leading
underscore keeps it out of discovery)."""

from __future__ import annotations

import argparse

LOCAL = "local"


def add_ray_arguments(parser: argparse.ArgumentParser) -> None:
    """``--ray [ADDRESS]``, ``--ray-cpus-per-task``, ``--ray-gpus-per-task``,
    ``--ray-retries``, ``--ray-local-cpus``, ``--ray-dashboard``."""
    group = parser.add_argument_group("Ray (a local instance, or a cluster)")
    group.add_argument("--ray", nargs="?", const=LOCAL, default=None, metavar="ADDRESS",
                       help="run as Ray tasks: alone, on a new local Ray instance (no dashboard; on the loopback "
                            "interface, token-authenticated); 'auto' for the cluster this node belongs to; "
                            "HOST:PORT of a head node; ray://HOST:PORT for a Ray client server")
    group.add_argument("--ray-cpus-per-task", type=float, default=1.0, metavar="C",
                       help="CPUs Ray reserves per task (default 1)")
    group.add_argument("--ray-gpus-per-task", type=float, default=0.0, metavar="G",
                       help="GPUs Ray reserves per task (default 0; fractions share a GPU)")
    group.add_argument("--ray-retries", type=int, default=2, metavar="N",
                       help="reruns of a task whose worker or node died, before it counts as failed (default 2)")
    group.add_argument("--ray-local-cpus", type=int, default=None, metavar="N",
                       help="CPUs of the local instance (default: all of this machine's)")
    group.add_argument("--ray-dashboard", action="store_true",
                       help="start the local instance's dashboard (on 127.0.0.1)")


def ray_options(args: argparse.Namespace):
    """``RayOptions`` from the flags, or None without ``--ray``; ConfigError naming the flag
    (never an internal field name) for a value out of range or an address of no known form."""
    if args.ray is None:
        return None
    from nerfels.errors import ConfigError
    from nerfels.eval.ray_backend import RayOptions, address_problem

    for flag, value, ok, want in (
            ("--ray-cpus-per-task", args.ray_cpus_per_task, args.ray_cpus_per_task > 0, "a number > 0"),
            ("--ray-gpus-per-task", args.ray_gpus_per_task, args.ray_gpus_per_task >= 0, "a number >= 0"),
            ("--ray-retries", args.ray_retries, args.ray_retries >= 0, "an integer >= 0"),
            ("--ray-local-cpus", args.ray_local_cpus, args.ray_local_cpus is None or args.ray_local_cpus >= 1,
             "an integer >= 1")):
        if not ok:
            raise ConfigError(f"{flag} must be {want}, got {value}")
    if args.ray != LOCAL and address_problem(args.ray):
        raise ConfigError(f"--ray {args.ray}: {address_problem(args.ray)}")

    return RayOptions(address=None if args.ray == LOCAL else args.ray, cpus_per_task=args.ray_cpus_per_task,
                      gpus_per_task=args.ray_gpus_per_task, max_retries=args.ray_retries,
                      local_cpus=args.ray_local_cpus, dashboard=args.ray_dashboard)
