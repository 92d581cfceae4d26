import numpy as np
import pytest

from agent.errors import AgentError
from agent.maths.links import BurstParams, LinkProfile, link_mask, links_up
from agent.maths.stability import jointly_connected
from agent.maths.topology import edges, make_topology, paper_topology


def test_both_ends_agree_and_answers_repeat():
    profile = LinkProfile(loss_p=0.4, burst=BurstParams(0.1, 0.3), schedule="assumption1", seed=11)
    i = np.arange(1, 200)
    j = np.arange(2, 201)[::-1]
    for slot in (0, 7, 1234):
        a = links_up(profile, i, j, slot)
        assert np.array_equal(a, links_up(profile, j, i, slot))
        assert np.array_equal(a, links_up(LinkProfile(**profile.__dict__), i, j, slot))
    # another seed is another draw
    other = LinkProfile(loss_p=0.4, seed=12)
    assert not np.array_equal(links_up(other, i, j, 3), links_up(LinkProfile(loss_p=0.4, seed=11), i, j, 3))


def test_bernoulli_loss_rate():
    profile = LinkProfile(loss_p=0.3, seed=2)
    i, j = np.ones(500, int), np.arange(2, 502)
    up = np.array([links_up(profile, i, j, t) for t in range(200)])
    assert up.mean() == pytest.approx(0.7, abs=0.01)
    # independent over slots: the chance a link is up twice in a row is 0.49
    assert (up[1:] & up[:-1]).mean() == pytest.approx(0.49, abs=0.015)


def test_assumption1_each_link_fails_at_most_kappa_slots_per_interval():
    profile = LinkProfile(schedule="assumption1", interval_slots=4, kappa_slots=2, seed=4)
    w = make_topology("complete", 12)
    e = edges(w)
    up = np.array([links_up(profile, e[:, 0] + 1, e[:, 1] + 1, t) for t in range(400)])
    per_interval = up.reshape(100, 4, -1)
    down = (~per_interval).sum(axis=1)
    assert down.max() == 2 and down.min() == 0
    # a failure is one run of consecutive slots
    for k in range(100):
        for col in range(per_interval.shape[2]):
            slots = np.flatnonzero(~per_interval[k, :, col])
            assert len(slots) == 0 or slots[-1] - slots[0] == len(slots) - 1
    # so every interval's union graph is the whole graph
    for k in range(100):
        assert jointly_connected([link_mask(profile, w, 4 * k + s) for s in range(4)])


def test_gilbert_elliott_bursts_have_the_model_statistics():
    burst = BurstParams(p_good_bad=0.05, p_bad_good=0.25, loss_good=0.0, loss_bad=1.0, block_slots=200)
    profile = LinkProfile(burst=burst, seed=8)
    i, j = np.ones(300, int), np.arange(2, 302)
    up = np.array([links_up(profile, i, j, t) for t in range(200)])
    assert (~up).mean() == pytest.approx(burst.p_bad, abs=0.02)  # stationary loss = 1/6
    runs = []
    for col in range(up.shape[1]):
        down = np.concatenate([[0], (~up[:, col]).astype(int), [0]])
        starts, stops = np.flatnonzero(np.diff(down) == 1), np.flatnonzero(np.diff(down) == -1)
        runs += (stops - starts).tolist()
    assert np.mean(runs) == pytest.approx(1 / burst.p_bad_good, rel=0.1)  # geometric, mean 4


def test_link_mask_is_symmetric_and_respects_range():
    w = paper_topology()
    pos = np.zeros((11, 2))
    pos[:, 1] = np.arange(11) * 3.0
    profile = LinkProfile(loss_p=0.3, range_m=7.0, seed=1)
    for t in range(50):
        wt = link_mask(profile, w, t, positions=pos)
        assert np.array_equal(wt, wt.T)
        assert np.all(wt <= w)
        far = np.abs(pos[:, None, 1] - pos[None, :, 1]) > 7.0
        assert not np.any(wt[far])
    assert np.array_equal(link_mask(LinkProfile(), w, 5), w)


@pytest.mark.parametrize("kwargs", [
    {"loss_p": 1.5}, {"loss_p": -0.1}, {"schedule": "weekly"}, {"interval_slots": 0},
    {"kappa_slots": 4, "interval_slots": 4}, {"range_m": -1.0}, {"delay_s": -1.0}, {"seed": 1.5},
])
def test_bad_profiles_are_rejected(kwargs):
    with pytest.raises(AgentError) as info:
        LinkProfile(**kwargs)
    assert isinstance(info.value, ValueError)


def test_profile_round_trips_through_a_dict_and_rejects_unknown_fields():
    p = LinkProfile(loss_p=0.1, burst=BurstParams(0.1, 0.5), schedule="assumption1", seed=3)
    assert LinkProfile.from_dict(p.to_dict()) == p
    with pytest.raises(AgentError):
        LinkProfile.from_dict({"loss": 0.1})
    with pytest.raises(AgentError):
        LinkProfile.from_dict({"burst": {"p_good_bad": 2.0, "p_bad_good": 0.1}})
