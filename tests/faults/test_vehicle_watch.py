"""The ground truth's clock: each vehicle's position is placed at the instant the vehicle
stamped it, whatever held the datagram up on its way (tests.faults.vehicle_watch)."""

from __future__ import annotations

import pytest

from tests.faults.vehicle_watch import VehicleClock


def test_a_held_up_burst_is_placed_at_the_instants_the_vehicle_stamped():
    clock = VehicleClock(speedup=1.0)
    boot0_s = 1000.0  # wall time at the vehicle's boot
    # 10 Hz, delivered within 1-3 ms
    for k in range(50):
        assert clock.wall_s(k * 100, boot0_s + k * 0.1 + 0.001 + 0.002 * (k % 2)) == pytest.approx(
            boot0_s + k * 0.1 + 0.001)
    # then 0.4 s of positions held up and read at once (a descheduled proxy, a full queue)
    burst = [clock.wall_s(k * 100, boot0_s + 5.4 + 0.001) for k in range(50, 55)]
    assert burst == pytest.approx([boot0_s + k * 0.1 + 0.001 for k in range(50, 55)])


def test_the_clock_follows_a_reboot_and_a_slip_of_simulated_time():
    clock = VehicleClock(speedup=2.0, window_s=10.0)
    # simulated ms at twice the wall's pace
    assert clock.wall_s(20_000, 500.0) == pytest.approx(500.0)
    assert clock.wall_s(20_200, 500.1) == pytest.approx(500.1)
    # rebooted: its clock starts from 0 again, the old offset would place it 10 s back
    assert clock.wall_s(0, 503.0) == pytest.approx(503.0)
    assert clock.wall_s(200, 503.1) == pytest.approx(503.1)
    # simulated time slipped 3 s behind the wall for good: placed early until the window has
    # passed (a position out of MAX_AGE_S of the others is left out), then on time again
    for k in range(1, 130):
        at = clock.wall_s(200 + 200 * k, 503.1 + 3.0 + 0.1 * k)
    assert at == pytest.approx(503.1 + 3.0 + 0.1 * 129)
