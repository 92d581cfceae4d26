"""`groundstation gains set K1,K2 | gains auto`: the formation controller's K and sigma."""

from __future__ import annotations

import argparse

HELP = "set the formation gains K = [k1, k2] and sigma, or design them for the topology"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("set", help="set K1,K2")
    s.add_argument("gains", metavar="K1,K2")
    a = sub.add_parser("auto", help="the gains minimising the closed loop's spectral radius")
    for q in (s, a):
        q.add_argument("--sigma", type=float, default=None, metavar="S",
                       help="control period sigma in seconds (default: what the swarm runs)")
        q.add_argument("--step-delay", type=float, default=None, metavar="F",
                       help="when in each period the synchronous step is computed, as a share of "
                            "it after the slot's states go out (default: what the swarm runs, 0.4)")
        add_swarm_options(q)


def _parse_gains(text: str) -> tuple[float, float]:
    from groundstation.swarm_control import SettingRefused

    try:
        k1, k2 = (float(v) for v in text.split(","))
    except ValueError:
        raise SettingRefused(f"gains {text!r}: expected K1,K2 (e.g. 0.4,0.39)") from None
    return k1, k2


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from agent.bus import payloads as pl
    from agent.maths import stability
    from agent.maths.errors import MathsError
    from agent.settings import SettingsApplier
    from groundstation.swarm_control import SettingRefused, report, swarm_control

    with swarm_control(args) as swarm:
        # What the swarm runs now (its topology, its sigma), as an agent sees it.
        probe = SettingsApplier(min(swarm.members or {1}))
        for s in sorted(swarm.current.values(), key=lambda s: s.revision):
            probe.offer(s)
        sigma = args.sigma if args.sigma is not None else probe.config.sigma_s
        delay = args.step_delay if args.step_delay is not None else probe.config.step_delay_fraction
        w = probe.config.w
        try:
            if args.action == "auto":
                if w is None:
                    raise SettingRefused("gains auto: the swarm runs no formation yet, so there "
                                         "is no topology to design the gains for")
                k1, k2, _radius = stability.design_gains([np.asarray(w)], sigma)
            else:
                k1, k2 = _parse_gains(args.gains)
            setting = pl.GainsSetting(k1=k1, k2=k2, sigma_s=sigma, step_delay_fraction=delay)
        except (MathsError, pl.PayloadError) as exc:
            raise SettingRefused(f"gains: {exc}") from None
        applied = swarm.send(setting, force=args.force, timeout_s=args.timeout)
        detail = ""
        if w is not None and len(w) > 1:
            a = stability.analyse(np.asarray(w), sigma, k1, k2)
            steps = f"{a.steps_to_1000x:.0f}" if a.steps_to_1000x is not None and np.isfinite(a.steps_to_1000x) else "never"
            detail = (f"; spectral radius {a.spectral_radius:.4f}, paper condition "
                      f"{'met' if a.paper_condition else 'not met'}, 1000x in {steps} steps")
        return report(applied, f"k1={k1:.4g}, k2={k2:.4g}, sigma={sigma:g} s, step delay {delay:g} T{detail}")
