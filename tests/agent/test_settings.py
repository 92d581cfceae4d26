"""Settings -> controller configuration: validation, pending combinations, keep last good."""

import math

import numpy as np
import pytest

from agent.bus.payloads import (AvoidanceSetting, FlightSetting, FormationSetting, GainsSetting,
                                LinksSetting, OriginSetting, RouteSetting, TopologySetting)
from agent.maths.shapes import paper_v
from agent.settings import SettingsApplier, check_config, ControllerConfig


def v_formation(rev, n=11):
    return FormationSetting(revision=rev, offsets_ned_m=paper_v()[:n], shape="v")


def complete(rev, n):
    return TopologySetting(revision=rev, n=n, name="complete",
                           edges=[(a, b) for a in range(1, n + 1) for b in range(a + 1, n + 1)])


def test_defaults_cannot_fly_until_origin_and_formation():
    a = SettingsApplier(own_id=3)
    assert not a.config.can_fly_formation
    assert a.offer(OriginSetting(revision=1, lat_deg=47.0, lon_deg=8.0, alt_m=500.0))
    assert a.offer(v_formation(2))
    cfg = a.config
    assert cfg.can_fly_formation and cfg.n == 11 and cfg.row == 2
    assert np.allclose(cfg.offsets_m[2], [0, -2])
    # default topology: the paper's path, connected, over the same 11 UAVs
    assert cfg.w.shape == (11, 11) and cfg.w.sum() == 20


def test_older_or_equal_revision_ignored():
    a = SettingsApplier(own_id=1)
    assert a.offer(GainsSetting(revision=10, k1=0.4, k2=0.39, sigma_s=0.5))
    assert not a.offer(GainsSetting(revision=10, k1=0.3, k2=0.2, sigma_s=0.5))
    assert not a.offer(GainsSetting(revision=5, k1=0.3, k2=0.2, sigma_s=0.5))
    assert a.config.gains.k1 == 0.4 and a.rejected == 0


@pytest.mark.parametrize("bad, reason", [
    (AvoidanceSetting(revision=9, c_m=8, c0_m=1.5, accel_mps2=3, phi_a=0.6, phi_p=0.3, phi_n=0.2,
                      hysteresis_m=2, sense_radius_m=20, body_radius_m=0.5), "phi"),
    (TopologySetting(revision=9, n=11, edges=[(1, 2), (3, 4)]), "not connected"),
    (GainsSetting(revision=9, k1=0.9, k2=0.99, sigma_s=2.0), "unstable"),
    (FlightSetting(revision=9, action="land", ids=[1, 42]), "unknown UAV"),
    (FormationSetting(revision=9, offsets_ned_m=paper_v()[:2]), "no offset"),
])
def test_unsound_settings_rejected_and_last_good_kept(bad, reason):
    a = SettingsApplier(own_id=5)
    a.offer(OriginSetting(revision=1, lat_deg=47.0, lon_deg=8.0, alt_m=500.0))
    a.offer(v_formation(2))
    before = a.config
    assert not a.offer(bad)
    assert a.rejected == 1 and reason in a.last_rejection
    assert a.config is before
    assert bad.KIND not in a.running or a.running[bad.KIND].revision != 9


def test_size_change_waits_for_matching_topology():
    a = SettingsApplier(own_id=2)
    a.offer(v_formation(1))
    assert a.offer(complete(2, 11))
    # a 5-UAV formation against the explicit 11-UAV topology: rejected, but kept pending
    assert not a.offer(v_formation(3, n=5))
    assert a.config.n == 11 and a.rejected == 1
    # the matching topology completes it: both now run
    assert a.offer(complete(4, 5))
    assert a.config.n == 5 and a.config.w.shape == (5, 5)
    assert a.running["formation"].revision == 3 and a.running["topology"].revision == 4


def test_links_route_and_gains_mapping():
    a = SettingsApplier(own_id=1)
    a.offer(v_formation(1))
    assert a.offer(LinksSetting(revision=2_000_000_000, loss_p=0.3, seed=7, schedule="assumption1",
                                interval_slots=4, kappa_slots=2, delay_s=0.1))
    cfg = a.config
    assert cfg.links.loss_p == 0.3 and cfg.links.seed == 7 and cfg.links.kappa_slots == 2
    assert cfg.links_epoch_s == pytest.approx(2.0)
    assert a.offer(RouteSetting(revision=3_000_000_000, waypoints_ned_m=[[0, 0], [100, 0]], speed_mps=2))
    assert a.config.route.start_s == pytest.approx(3.0)
    assert not a.offer(RouteSetting(revision=4_000_000_000, waypoints_ned_m=[[0, 0]], speed_mps=0))
    assert a.config.route.speed_mps == 2
    assert a.offer(GainsSetting(revision=5, k1=0.3, k2=0.35, sigma_s=0.25))
    assert a.config.sigma_s == 0.25


def test_check_config_without_formation_is_a_no_op():
    cfg = ControllerConfig(own_id=4)
    assert check_config(cfg) is cfg and not math.isnan(cfg.sigma_s)


def test_an_unsound_pending_setting_does_not_block_sound_ones():
    a = SettingsApplier(own_id=2)
    a.offer(v_formation(1))
    assert not a.offer(FlightSetting(revision=2, action="land", ids=[42]))
    assert a.offer(GainsSetting(revision=3, k1=0.3, k2=0.35, sigma_s=0.5))
    assert a.config.gains.k1 == 0.3 and a.config.flight is None and a.rejected == 1


def test_the_escape_speed_may_be_left_out_or_set():
    from agent.maths.avoidance import AvoidanceParams

    body = dict(c_m=8.0, c0_m=1.5, accel_mps2=3.0, phi_a=0.6, phi_p=0.3, phi_n=0.1, hysteresis_m=2.0,
                sense_radius_m=20.0, body_radius_m=0.5)
    for rev, extra, expected in ((1, {}, AvoidanceParams().escape_speed_mps), (2, {"escape_speed_mps": 1.5}, 1.5)):
        a = SettingsApplier(1)
        assert a.offer(AvoidanceSetting(revision=rev, **body, **extra)), a.last_rejection
        assert a.config.avoidance.escape_speed_mps == expected
