"""`groundstation links set|clear`: the link model every agent applies to what it receives."""

from __future__ import annotations

import argparse

HELP = "inject link loss (Bernoulli, bursts, Assumption-1 schedules, range, delay) or clear it"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.swarm_control import add_swarm_options

    sub = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    s = sub.add_parser("set", help="set the link profile")
    s.add_argument("--loss", type=float, default=0.0, metavar="P", help="per-slot loss probability of each link")
    s.add_argument("--burst", metavar="PGB,PBG[,LOSS_GOOD,LOSS_BAD]",
                   help="Gilbert-Elliott bursts: P(good->bad), P(bad->good) per slot, loss in each state")
    s.add_argument("--schedule", choices=("none", "assumption1"), default="none",
                   help="assumption1: each link fails at random for at most kappa slots in every T")
    s.add_argument("--interval", type=int, default=4, metavar="T", help="slots per interval (default 4)")
    s.add_argument("--kappa", type=int, default=2, metavar="K", help="longest failure in slots (default 2)")
    s.add_argument("--range", type=float, default=None, metavar="M", help="links longer than this are down")
    s.add_argument("--delay", type=float, default=0.0, metavar="S", help="added delay in seconds")
    s.add_argument("--seed", type=int, default=0, help="seed shared by both ends of every link")
    s.add_argument("--slot", type=float, default=None, metavar="S", help="slot length in s (default: sigma)")
    c = sub.add_parser("clear", help="no injected loss")
    add_swarm_options(s)
    add_swarm_options(c, force=False)


def _burst(text: str | None):
    from agent.bus import payloads as pl
    from groundstation.swarm_control import SettingRefused

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
        names = ("p_good_bad", "p_bad_good", "loss_good", "loss_bad")
        if len(values) not in (2, 4):
            raise ValueError
        return pl.BurstSetting(**dict(zip(names, values)))
    except ValueError as exc:
        raise SettingRefused(f"--burst {text!r}: expected PGB,PBG[,LOSS_GOOD,LOSS_BAD] "
                             f"probabilities ({exc})") from None


def run(args: argparse.Namespace) -> int:
    from agent.bus import payloads as pl
    from agent.maths.errors import MathsError
    from agent.maths.links import LinkProfile
    from groundstation.swarm_control import SettingRefused, report, swarm_control

    try:
        if args.action == "clear":
            setting = pl.LinksSetting()
        else:
            setting = pl.LinksSetting(loss_p=args.loss, burst=_burst(args.burst), schedule=args.schedule,
                                      interval_slots=args.interval, kappa_slots=args.kappa,
                                      range_m=args.range, delay_s=args.delay, seed=args.seed,
                                      slot_s=args.slot)
        profile = LinkProfile.from_dict(setting.body(exclude=("slot_s",)))
    except (MathsError, pl.PayloadError) as exc:
        raise SettingRefused(f"links: {exc}") from None
    if setting.schedule == "assumption1" and not profile.meets_assumption1:
        print(f"links: warning: kappa={setting.kappa_slots} with T={setting.interval_slots} (or extra "
              "loss) does not meet Assumption 1; convergence is not guaranteed", flush=True)
    with swarm_control(args) as swarm:
        applied = swarm.send(setting, force=getattr(args, "force", False), timeout_s=args.timeout)
    if args.action == "clear":
        return report(applied, "no injected loss")
    parts = [f"loss {setting.loss_p:g}"]
    if setting.burst is not None:
        parts.append(f"bursts {setting.burst.p_good_bad:g}/{setting.burst.p_bad_good:g}")
    if setting.schedule == "assumption1":
        parts.append(f"assumption1 T={setting.interval_slots} kappa={setting.kappa_slots}")
    if setting.range_m is not None:
        parts.append(f"range {setting.range_m:g} m")
    if setting.delay_s:
        parts.append(f"delay {setting.delay_s:g} s")
    parts.append(f"seed {setting.seed}")
    return report(applied, ", ".join(parts))
