"""The key space: builders and parsers agree, wildcards match what they should and only that."""

from __future__ import annotations

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.bus import keys

names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}", fullmatch=True)
ids = st.integers(keys.MIN_UAV_ID, keys.MAX_UAV_ID)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(swarm=names, uav_id=ids, name=names, kind=st.sampled_from(keys.SETTING_KINDS))
def test_builders_and_parser_round_trip(swarm, uav_id, name, kind):
    assert keys.parse_key(keys.state_key(swarm, uav_id)) == keys.ParsedKey(swarm, "state", uav_id=uav_id)
    assert keys.parse_key(keys.stats_key(swarm, uav_id)) == keys.ParsedKey(swarm, "stats", uav_id=uav_id)
    assert keys.parse_key(keys.presence_key(swarm, uav_id)) == keys.ParsedKey(swarm, "presence", uav_id=uav_id)
    assert keys.parse_key(keys.cmd_key(swarm, kind)) == keys.ParsedKey(swarm, "cmd", kind=kind)
    assert keys.parse_key(keys.intruder_key(swarm, name)) == keys.ParsedKey(swarm, "intruder", name=name)


def _matches(wildcard: str, key: str) -> bool:
    return zenoh.KeyExpr(wildcard).intersects(zenoh.KeyExpr(key))


def test_wildcards_select_their_topic_only():
    s = "alpha"
    concrete = {
        "state": keys.state_key(s, 7),
        "stats": keys.stats_key(s, 7),
        "presence": keys.presence_key(s, 7),
        "cmd": keys.cmd_key(s, "gains"),
        "intruder": keys.intruder_key(s, "bird-1"),
    }
    wildcards = {
        "state": keys.all_states(s),
        "stats": keys.all_stats(s),
        "presence": keys.all_presence(s),
        "cmd": keys.all_cmds(s),
        "intruder": keys.all_intruders(s),
    }
    for topic, wildcard in wildcards.items():
        hits = {t for t, key in concrete.items() if _matches(wildcard, key)}
        assert hits == {topic}, wildcard
    assert all(_matches(keys.all_swarm(s), key) for key in concrete.values())
    # another swarm's keys never match
    assert not _matches(keys.all_swarm(s), keys.state_key("alpha2", 7))


@pytest.mark.parametrize("bad", ["", "a/b", "*", "a*", "**", "$x", "a b", "-lead", "é", "x" * 65, "a?b", "a#b"])
def test_bad_names_are_refused(bad):
    with pytest.raises(keys.BusKeyError):
        keys.state_key(bad, 1)
    with pytest.raises(keys.BusKeyError):
        keys.intruder_key("s", bad)


@pytest.mark.parametrize("bad", [0, 255, -1, True, 1.0, "1"])
def test_bad_ids_are_refused(bad):
    with pytest.raises(keys.BusKeyError):
        keys.state_key("s", bad)


def test_unknown_kind_is_refused():
    with pytest.raises(keys.BusKeyError, match="unknown setting kind"):
        keys.cmd_key("s", "speed")


@pytest.mark.parametrize(
    "bad",
    [
        "swarm/s/uav/01/state",
        "swarm/s/uav/+1/state",
        "swarm/s/uav/255/state",
        "swarm/s/uav/1/velocity",
        "swarm/s/uav/1/state/extra",
        "swarm/s/cmd/nope",
        "swarm/s/cmd",
        "swarm/s/intruder/a*b",
        "other/s/uav/1/state",
        "swarm/s*/uav/1/state",
        "swarm/s/uav/١/state",  # an Arabic-Indic digit: isdigit() but not canonical ASCII
    ],
)
def test_parser_refuses_keys_outside_the_space(bad):
    with pytest.raises(keys.BusKeyError):
        keys.parse_key(bad)


def test_errors_are_agent_value_errors():
    from agent.errors import AgentError

    with pytest.raises(AgentError):
        keys.check_uav_id(0)
    with pytest.raises(ValueError):
        keys.check_name("a/b")


def test_region_tokens_name_a_cell_and_parse_back():
    from agent.bus.keys import REGION_CELL_M, cell_of, parse_key, region_key

    for pos, cell in [((0.0, 0.0), (0, 0)), ((-0.01, REGION_CELL_M), (-1, 1)),
                      ((-3 * REGION_CELL_M, 2.5 * REGION_CELL_M, -10.0), (-3, 2))]:
        assert cell_of(pos) == cell
        key = region_key("s", cell, 7)
        parsed = parse_key(key)
        assert (parsed.topic, parsed.uav_id, parsed.cell) == ("region", 7, cell)


@pytest.mark.parametrize("key", ["swarm/s/region/1/7", "swarm/s/region/1_2_3/7", "swarm/s/region/-0_1/7",
                                 "swarm/s/region/01_1/7", "swarm/s/region/1_+1/7", "swarm/s/region/a_1/7",
                                 "swarm/s/region/1_1/0", "swarm/s/region/1_1", "swarm/s/region/99999999_1/7"])
def test_malformed_region_keys_are_refused(key):
    from agent.bus.keys import BusKeyError, parse_key

    with pytest.raises(BusKeyError):
        parse_key(key)


@pytest.mark.parametrize("pos", [(float("nan"), 0.0), (0.0, float("inf")), (1e12, 0.0)])
def test_a_position_outside_the_key_space_has_no_cell(pos):
    from agent.bus.keys import BusKeyError, cell_of

    with pytest.raises(BusKeyError):
        cell_of(pos)
