"""`groundstation topology set NAME|FILE`: the communication graph W the formation uses."""

from __future__ import annotations

import argparse

HELP = "set the topology (paper, chain, ring, complete, knn, disk, or a .json/.csv file)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("set", help=HELP)
    s.add_argument("topology", metavar="NAME|FILE")
    s.add_argument("--k", type=int, default=None, help="neighbours per UAV for knn (over the formation's slots)")
    s.add_argument("--radius", type=float, default=None, metavar="M",
                   help="link range for disk (over the formation's slots)")
    add_swarm_options(s)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agent.bus import payloads as pl
    from agent.maths import stability, topology
    from agent.maths.errors import MathsError
    from groundstation.swarm_control import SettingRefused, display_name, report, swarm_control

    with swarm_control(args) as swarm:
        n = swarm.n_uavs()
        formation = swarm.current.get("formation")
        slots = np.array(formation.offsets_ned_m) if formation is not None else None
        try:
            if args.topology.lower().endswith((".json", ".csv")):
                w = topology.load_topology(args.topology, n)
            else:
                w = topology.make_topology(args.topology, n, positions=slots, k=args.k, radius_m=args.radius)
            edges = tuple((int(i) + 1, int(j) + 1) for i, j in topology.edges(w))
            setting = pl.TopologySetting(n=n, edges=edges, name=display_name(args.topology))
        except (MathsError, pl.PayloadError) as exc:
            raise SettingRefused(f"topology {args.topology!r}: {exc}") from None
        applied = swarm.send(setting, force=args.force, timeout_s=args.timeout)
        eig = stability.laplacian_spectrum(w)
        return report(applied, f"{args.topology} over {n} UAVs, {len(edges)} links, "
                               f"lambda_2 {eig[1] if n > 1 else 0:.3f}, lambda_N {eig[-1]:.3f}")
