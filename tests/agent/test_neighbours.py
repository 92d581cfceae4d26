"""Neighbour table: newest state per UAV, staleness bound, added delay."""

from dataclasses import dataclass

from agent.neighbours import NeighbourTable


@dataclass(frozen=True)
class St:
    seq: int
    stamp_s: float
    slot: int | None = None


def heard(t, now_s, max_age_s):
    return t.step_view(0, now_s, max_age_s)[1]


def silent(t, now_s, max_age_s):
    return t.step_view(0, now_s, max_age_s)[2]


def test_fresh_serves_newest_and_drops_stale():
    t = NeighbourTable(own_id=1)
    assert t.offer(2, St(0, 10.0))
    assert t.offer(2, St(1, 10.1))
    assert t.offer(3, St(5, 9.0))
    fresh = heard(t, now_s=10.2, max_age_s=0.3)
    assert list(fresh) == [2]
    assert fresh[2].seq == 1
    # once UAV 2 falls silent for longer than the bound, its link counts as broken
    assert heard(t, now_s=10.41, max_age_s=0.3) == {}


def test_own_duplicate_and_out_of_order_samples_ignored():
    t = NeighbourTable(own_id=1)
    assert not t.offer(1, St(0, 1.0))
    assert t.offer(2, St(3, 1.0))
    assert not t.offer(2, St(2, 0.9))
    assert not t.offer(2, St(3, 1.0))
    assert t.out_of_order == 2
    assert t.known_ids() == [2]


def test_newest_is_the_last_state_kept_and_none_once_forgotten_or_never_heard():
    t = NeighbourTable(own_id=1)
    t.offer(2, St(3, 1.0))
    t.offer(2, St(2, 0.9))  # out of order: not kept
    assert t.newest(2) == St(3, 1.0) and t.newest(3) is None
    t.forget(2)
    assert t.newest(2) is None and t.known_ids() == []


def test_restarted_sender_with_seq_zero_but_newer_stamp_is_accepted():
    t = NeighbourTable(own_id=1)
    t.offer(2, St(500, 1.0))
    assert t.offer(2, St(0, 5.0))
    assert heard(t, 5.0, 0.5)[2].seq == 0


def test_a_uav_gone_silent_is_served_by_silent_until_it_speaks_again():
    t = NeighbourTable(own_id=1)
    t.offer(4, St(0, 1.0))
    t.offer(5, St(0, 1.9))
    assert list(heard(t, 2.0, 0.5)) == [5]
    assert silent(t, 2.0, 0.5) == {4: St(0, 1.0)}
    t.offer(4, St(0, 2.0))  # restarted: seq 0 again, newer stamp
    assert silent(t, 2.0, 0.5) == {}


def test_step_view_serves_the_slots_states_with_their_age_and_the_newest_heard_or_silent():
    t = NeighbourTable(own_id=1)
    for uav_id, states in {2: [(0, 9.9, 99), (1, 10.0, 100)],  # newest of the slot
                           3: [(0, 10.0, 100), (1, 10.1, 101)],  # the slot's, then a newer one
                           4: [(0, 9.0, 90)],  # silent
                           5: [(0, 9.95, None)],  # heard, no slot
                           6: [(0, 9.9, 99)]}.items():  # heard, not of the slot
        for seq, stamp, slot in states:
            assert t.offer(uav_id, St(seq, stamp, slot))
    of_slot, fresh, gone = t.step_view(100, 10.2, 0.35)
    assert sorted(of_slot) == [2, 3]
    assert of_slot[3].state == St(0, 10.0, 100) and abs(of_slot[3].age_s - 0.2) < 1e-9
    assert fresh == {2: St(1, 10.0, 100), 3: St(1, 10.1, 101), 5: St(0, 9.95), 6: St(0, 9.9, 99)}
    assert gone == {4: St(0, 9.0, 90)}
    (later,) = t.step_view(101, 10.2, 0.35)[0].values()
    assert later.uav_id == 3 and later.state == St(1, 10.1, 101) and abs(later.age_s - 0.1) < 1e-9
