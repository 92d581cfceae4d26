"""The agents' own step in lock step (groundstation.agent_lockstep): the reference for runs."""

import numpy as np
import pytest

from agent.bus.payloads import FormationSetting, GainsSetting, IntruderTrack, OriginSetting, TopologySetting
from agent.maths.shapes import make_shape
from groundstation.agent_lockstep import fly_agents
from groundstation.errors import GroundStationError

N = 5
LINE = make_shape("line", N, 5.0)
SETTINGS = [OriginSetting(revision=1, lat_deg=47.0, lon_deg=8.0, alt_m=400.0),
            TopologySetting(revision=2, n=N, edges=[(a, b) for a in range(1, N + 1) for b in range(a + 1, N + 1)]),
            GainsSetting(revision=3 * 10**9, k1=0.4, k2=0.39, sigma_s=0.5),
            FormationSetting(revision=4, offsets_ned_m=LINE, alt_m=10.0)]


def start(seed=1):
    rng = np.random.default_rng(seed)
    x = np.zeros((N, 3))
    x[:, :2] = LINE + rng.normal(0.0, 3.0, (N, 2))
    x[:, 2] = -10.0
    return x, np.zeros((N, 3))


def test_the_agents_form_the_line_slot_by_slot():
    x0, v0 = start()
    run = fly_agents(SETTINGS, x0, v0, first_slot=100, slots=160, speedup=2.0)
    err = run.formation_error(LINE)
    assert list(run.slots[[0, -1]]) == [100, 260]
    assert err[0] > 2.0 and err[-1] < 0.1
    assert np.allclose(run.positions[:, :, 2], -10.0)  # horizontal only
    again = fly_agents(SETTINGS, x0, v0, first_slot=100, slots=160, speedup=2.0)
    assert np.array_equal(run.positions, again.positions)  # seeded: the same run


def test_an_intruder_through_the_line_makes_uavs_avoid_and_nobody_touches_it():
    x0, v0 = np.zeros((N, 3)), np.zeros((N, 3))
    x0[:, :2], x0[:, 2] = LINE, -10.0
    t0 = 3.0 + 100 * 0.25  # slot 100's instant on the gains setting's grid at speedup 2
    track = IntruderTrack(name="bird", pos_ned_m=[0.5, 20.0, -10.0], vel_ned_mps=[0.0, -2.0, 0.0],
                          radius_m=0.5, stamp_s=t0)
    run = fly_agents(SETTINGS, x0, v0, first_slot=100, slots=120, speedup=2.0, intruders=[track])
    assert run.avoided()
    t_sim = (run.slots - 100) * 0.5
    bird = np.array([0.5, 20.0])[None] + np.outer(t_sim, [0.0, -2.0])
    gap = np.linalg.norm(run.positions[:, :, :2] - bird[:, None, :], axis=2) - 0.5
    assert gap.min() > 0.5  # no UAV's body (radius 0.5 m) touched it


def test_settings_that_fly_no_formation_are_refused():
    x0, v0 = start()
    with pytest.raises(GroundStationError, match="formation"):
        fly_agents(SETTINGS[:2], x0, v0, 0, 10, 1.0)
    with pytest.raises(GroundStationError, match=r"\(N, 3\)"):
        fly_agents(SETTINGS, x0[:, :2], v0, 0, 10, 1.0)
