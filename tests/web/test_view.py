"""What the page is given of a swarm (groundstation.web.view), fed by hand: UAVs with their
formation slots, links coloured by what their ends counted, figures, settings and events."""

from __future__ import annotations

import pytest

from agent.bus import payloads as pl
from groundstation.web.view import SwarmView, link_state, slots

T0 = 1_700_000_000.0


def state(uav_id: int, pos, mode="formation", **kw) -> pl.UavState:
    return pl.UavState(id=uav_id, seq=1, stamp_s=T0, pos_ned_m=pos, vel_ned_mps=(1.0, 0.0, 0.0),
                       mode=mode, armed=True, **kw)


def stats(uav_id: int, links) -> pl.UavStats:
    return pl.UavStats(id=uav_id, stamp_s=T0, period_s=0.1, links=links)


def test_slots_are_the_offsets_about_the_swarms_centre():
    # UAVs 2 m north of a line's slots: the slots are the offsets moved by those 2 m
    offsets = [(0.0, -4.0), (0.0, 0.0), (0.0, 4.0)]
    got = slots({1: (2.0, -4.0, -10.0), 2: (2.0, 0.0, -10.0), 3: (3.0, 4.0, -12.0)}, offsets)
    assert got[1][:2] == pytest.approx([2 + 1 / 3, -4.0], abs=1e-3)  # mm, as sent
    assert got[3][2] == -12.0  # planar offsets: a slot at its UAV's own altitude


@pytest.mark.parametrize(("deltas", "expected"), [
    ([], "unknown"),
    ([{"used": 10}], "used"),
    ([{"used": 1, "dropped": 9}, {"used": 0, "dropped": 8}], "dropped"),
    ([{"out_of_range": 5}], "out_of_range"),
    ([{"used": 0, "stale": 2}], "stale"),
    ([{"used": 2, "late": 7}], "late"),
])
def test_link_state(deltas, expected):
    assert link_state(deltas) == expected


def test_a_frame_of_a_flying_swarm():
    topology = pl.TopologySetting(n=3, edges=[(1, 2), (2, 3)], name="chain")
    gains = pl.GainsSetting(k1=0.4, k2=0.39, sigma_s=0.5)
    view = SwarmView("s", {"topology": topology, "gains": gains})
    for i in (1, 2, 3):
        view.on_join(i, T0)
    formation = pl.FormationSetting(offsets_ned_m=[(0, -4), (0, 0), (0, 4)], shape="line")
    view.on_setting(formation, T0)
    for i, e in ((1, -4.0), (2, 0.0), (3, 4.0)):
        view.on_state(state(i, (0.0, e, -10.0), revisions={"formation": formation.revision},
                            shielded=i == 3), T0)
    for used in (10, 20):  # two reports of UAV 2: its link to 1 carries states, to 3 drops them
        view.on_stats(stats(2, [pl.LinkStat(peer_id=1, used=used), pl.LinkStat(peer_id=3, dropped=used)]), T0)
    view.on_intruder(pl.IntruderTrack(name="bird", pos_ned_m=(20, 0, -10), vel_ned_mps=(-1, 0, 0),
                                      radius_m=2.0, stamp_s=T0), T0)
    frame = view.frame(T0 + 1)
    assert [u["id"] for u in frame["uavs"]] == [1, 2, 3]
    assert frame["uavs"][0]["slot"] == [0.0, -4.0, -10.0] and frame["uavs"][0]["alt"] == 10.0
    assert [u["shielded"] for u in frame["uavs"]] == [False, False, True]  # held by the shield
    assert frame["figures"]["formation_error_m"] == 0.0
    assert frame["figures"]["min_separation_m"] == 4.0
    assert {(e["a"], e["b"]): e["state"] for e in frame["edges"]} == {(1, 2): "used", (2, 3): "dropped"}
    assert frame["intruders"][0]["radius"] == 2.0 and frame["intruders"][0]["track"] == [[20.0, 0.0, -10.0]]
    assert frame["settings"]["formation"]["shape"] == "line"
    assert 0 < frame["settings"]["gains"]["spectral_radius"] < 1  # stable over the chain
    texts = [e["text"] for e in frame["events"]]
    assert texts[:3] == ["agent 1 joined", "agent 2 joined", "agent 3 joined"]
    assert "formation line sent by groundstation" in texts
    assert "formation running on all 3 UAVs" in texts
    assert "intruder bird tracked" in texts
    # events go out once; a page that opens later gets them (and the figures) in its snapshot
    assert view.frame(T0 + 1.2)["events"] == []
    snap = view.snapshot()
    assert len(snap["history"]) == 2 and [e["text"] for e in snap["events"]] == texts


def test_events_of_avoidance_links_and_lost_agents():
    topology = pl.TopologySetting(n=2, edges=[(1, 2)])
    view = SwarmView("s", {"topology": topology})
    view.on_join(1, T0)
    view.on_join(2, T0)
    view.on_state(state(1, (0, 0, -5)), T0)
    view.on_state(state(1, (0, 0, -5), mode="avoid"), T0 + 1)
    view.on_state(state(1, (0, 0, -5)), T0 + 2)
    for used, dropped in ((0, 0), (10, 0), (10, 10)):
        view.on_stats(stats(1, [pl.LinkStat(peer_id=2, used=used, dropped=dropped)]), T0)
        view.frame(T0 + 3)
    view.on_leave(2, T0 + 4)
    frame = view.frame(T0 + 4)
    texts = [e.text for e in view.events]
    assert "UAV 1 entered avoidance" in texts and "UAV 1 left avoidance (formation)" in texts
    assert "link 1-2 cut (dropped)" in texts and "agent 2 lost" in texts
    assert frame["figures"]["reporting"] == 1 and frame["figures"]["min_separation_m"] is None
