"""Neighbour table: newest state per UAV, staleness bound, added delay."""

from dataclasses import dataclass

from agent.neighbours import NeighbourTable


@dataclass(frozen=True)
class St:
    seq: int
    stamp_s: float


def test_fresh_serves_newest_and_drops_stale():
    t = NeighbourTable(own_id=1)
    assert t.offer(2, St(0, 10.0))
    assert t.offer(2, St(1, 10.1))
    assert t.offer(3, St(5, 9.0))
    fresh = t.fresh(now_s=10.2, max_age_s=0.3)
    assert [f.uav_id for f in fresh] == [2]
    assert fresh[0].state.seq == 1
    assert abs(fresh[0].age_s - 0.1) < 1e-9
    # once UAV 2 falls silent for longer than the bound, its link counts as broken
    assert t.fresh(now_s=10.41, max_age_s=0.3) == []


def test_own_duplicate_and_out_of_order_samples_ignored():
    t = NeighbourTable(own_id=1)
    assert not t.offer(1, St(0, 1.0))
    assert t.offer(2, St(3, 1.0))
    assert not t.offer(2, St(2, 0.9))
    assert not t.offer(2, St(3, 1.0))
    assert t.out_of_order == 2
    assert t.known_ids() == [2]


def test_restarted_sender_with_seq_zero_but_newer_stamp_is_accepted():
    t = NeighbourTable(own_id=1)
    t.offer(2, St(500, 1.0))
    assert t.offer(2, St(0, 5.0))
    assert t.fresh(5.0, 0.5)[0].state.seq == 0


def test_a_uav_gone_silent_is_served_by_silent_until_it_speaks_again():
    t = NeighbourTable(own_id=1)
    t.offer(4, St(0, 1.0))
    t.offer(5, St(0, 1.9))
    assert [f.uav_id for f in t.fresh(2.0, 0.5)] == [5]
    (gone,) = t.silent(2.0, 0.5)
    assert gone.uav_id == 4 and gone.state.seq == 0 and abs(gone.age_s - 1.0) < 1e-9
    t.offer(4, St(0, 2.0))  # restarted: seq 0 again, newer stamp
    assert t.silent(2.0, 0.5) == []


@dataclass(frozen=True)
class Slotted:
    seq: int
    stamp_s: float
    slot: int | None


def test_step_view_is_of_slot_fresh_and_silent_in_one_pass():
    t = NeighbourTable(own_id=1)
    for uav_id, states in {2: [(0, 9.9, 99), (1, 10.0, 100)],  # newest of the slot
                           3: [(0, 10.0, 100), (1, 10.1, 101)],  # the slot's, then a newer one
                           4: [(0, 9.0, 90)],  # silent
                           5: [(0, 9.95, None)],  # heard, no slot
                           6: [(0, 9.9, 99)]}.items():  # heard, not of the slot
        for seq, stamp, slot in states:
            assert t.offer(uav_id, Slotted(seq, stamp, slot))
    for now_s, max_age_s in ((10.2, 0.35), (10.2, 5.0), (12.0, 0.35)):
        of_slot, heard, silent = t.step_view(100, now_s, max_age_s)
        assert of_slot == t.of_slot(100, now_s)
        assert heard == {f.uav_id: f.state for f in t.fresh(now_s, max_age_s)}
        assert silent == {f.uav_id: f.state for f in t.silent(now_s, max_age_s)}
    assert sorted(t.step_view(100, 10.2, 0.35)[0]) == [2, 3]
