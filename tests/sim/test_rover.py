"""Rover: kinematics conventions (eq 3-4), slip (eq 5), f_e (eq 6), FFC, traps."""

import math

import numpy as np
import pytest

from delaycomp.sim.rover import Rover, load_rover_params, paper_slip
from delaycomp.sim.tracks import load_track


@pytest.fixture(scope="module")
def track_a():
    return load_track("A")


def drive(track, u_sv, u_sw, seconds, z0=1.0, ffc=True, params=None):
    rover = Rover(params or load_rover_params(), track, np.random.default_rng(0), ffc=ffc)
    rover.reset(*track.point_at(z0))
    out = []
    for _ in range(round(seconds / 0.1)):
        m = rover.step(*rover.saturate(u_sv, u_sw), 0.1)
        out.append((rover.pose, rover.v_s, m.v_s, m.w_s, rover.slip.copy(), rover.phi_rad.copy()))
    return rover, out


def test_paper_slip_is_std_slip_over_one_minus_it():
    # s = (v_d - v)/v with v = (1 - s_std) v_d  =>  s = s_std / (1 - s_std)
    assert paper_slip(0.2) == pytest.approx(0.25)
    assert paper_slip(0.0) == 0.0
    assert paper_slip(1.0) == pytest.approx(999.0)  # a spinning wheel: capped at s = 0.999


def test_straight_on_firm_ground_tracks_the_command(track_a):
    rover, out = drive(track_a, 0.08, 0.0, 20.0)  # stays on firm ground before the first trap
    assert rover.v_s == pytest.approx(0.08, abs=0.003)
    assert abs(rover.w_s) < 1e-3
    # moved the distance v t (minus the start-up), along +x (track A points along +x)
    assert rover.pose[0] - 1.0 == pytest.approx(0.08 * 20.0, abs=0.1)


def test_wheel_speeds_follow_E_b_inverse(track_a):
    rover = Rover(load_rover_params(), track_a, np.random.default_rng(0), ffc=False)
    b, r = rover.half_track_m, rover.radius_m
    w = rover.wheel_speed_commands(0.05, 0.1)
    # paper eq 3: v = (v_r + v_l)/2, w_s = (v_l - v_r)/(2b), positive w_s turns right
    v_r, v_l = w[0] * r, w[2] * r
    assert (v_r + v_l) / 2 == pytest.approx(0.05)
    assert (v_l - v_r) / (2 * b) == pytest.approx(0.1)


def test_positive_w_s_turns_right(track_a):
    rover, out = drive(track_a, 0.05, 0.1, 10.0)
    heading_change = rover.pose[2] - out[0][0][2]
    assert rover.w_s > 0.03
    assert heading_change < -0.2  # clockwise


def test_traps_slip_more_and_ffc_cancels_velocity_loss(track_a):
    trap = track_a.spec.sand_trap[0]
    z0 = trap.z_m - 1.5
    speeds = {}
    for ffc in (True, False):
        rover, out = drive(track_a, 0.08, 0.0, 35.0, z0=z0, ffc=ffc)
        slip = np.array([o[4] for o in out])
        phi = np.array([o[5] for o in out])
        inside = phi < 0.55
        outside = phi > 0.85
        assert inside.any() and outside.any()
        if ffc:
            assert slip[inside].mean() > 3 * max(slip[outside].mean(), 0.005)
        v_meas = np.array([o[2] for o in out])
        speeds[ffc] = np.mean(np.abs(0.08 - v_meas[inside.all(axis=1)]))
    # f_ev = u_sv - v_s inside the trap: the FFC removes most of it
    assert speeds[True] < 0.3 * speeds[False]
    assert speeds[False] > 0.005


def test_the_motor_delivers_the_ffc_range_and_caps_beyond_it(track_a):
    """rover.toml sizes the motor for the FFC's design range at the safe speed in a full-rate
    turn: (0.1 + 0.25 * 0.5) / (1 - 0.5) / 0.1 = 4.5 rad/s on the outer side; more is capped."""
    rover = Rover(load_rover_params(), track_a, np.random.default_rng(0))
    limit = rover.params.motor.max_wheel_speed_radps
    rover.slip_hat[:] = rover.params.ffc.max_slip_compensated
    w = rover.wheel_speed_commands(0.1, 0.5)  # turning right: the left (outer) side is fast
    assert w[2] == pytest.approx((0.1 + 0.25 * 0.5) / (1 - 0.5) / 0.1) and w[2] <= limit
    rover.slip_hat[:] = 0.8  # beyond the design range
    assert rover.wheel_speed_commands(0.1, 0.5).max() == pytest.approx(limit)


def test_saturate_clips_to_safe_limits(track_a):
    rover = Rover(load_rover_params(), track_a, np.random.default_rng(0))
    assert rover.saturate(0.3, -2.0) == (0.1, -rover.params.limits.max_yaw_rate_radps)
    assert math.isclose(rover.params.limits.max_speed_mps, 0.1)


def test_skid_steer_turns_are_left_right_symmetric(track_a):
    # Off the track (uniform phi_outside) a left and a right turn of the same command mirror
    # each other: the side forces of the Ishigami model are odd in the slip angle.
    params = load_rover_params()
    result = {}
    for sign in (1.0, -1.0):
        rover = Rover(params, track_a, np.random.default_rng(0), ffc=False)
        rover.reset(-100.0, -100.0, 0.0)
        for _ in range(60):
            rover.step(0.08, sign * 0.1, 0.1)
        result[sign] = (rover.v_s, rover.w_s, rover.slip.copy())
    (v_l, w_l, s_l), (v_r, w_r, s_r) = result[1.0], result[-1.0]
    assert w_l > 0.02 and w_r == pytest.approx(-w_l, rel=1e-9)
    assert v_r == pytest.approx(v_l, rel=1e-9)
    np.testing.assert_allclose(s_r, s_l[[2, 3, 0, 1]], rtol=1e-9)  # right side <-> left side
    # the skid costs yaw rate: the turn is wider than commanded (ICR expansion above 1)
    assert (v_l / w_l) / (0.08 / 0.1) > 1.1


def _slip_by_hand(rim_mps, ground_mps):
    """s = (r w - v) / max(|r w|, |v|, 1 mm/s): driving slip over the rim speed, skid over the
    ground speed, in the wheel's rolling direction (sign of r w; module docstring)."""
    direction = 1.0 if rim_mps >= 0.0 else -1.0
    return direction * (rim_mps - ground_mps) / max(abs(rim_mps), abs(ground_mps), 1e-3)


@pytest.mark.parametrize("ffc", [False, True])
def test_turn_on_the_spot_is_mirror_symmetric(track_a, ffc):
    """Turning on the spot on uniform ground (phi 0.9 before track A's first trap), the left
    wheels are the mirror image of the right ones: equal and opposite thrust, so no forward
    speed, and the same slip on all four wheels. (Read as a forward wheel skidding, a wheel
    driving backward brakes harder than its partner drives, and the rover crept backward at
    3.7 mm/s while turning at a sixth of the command.)"""
    rover, _ = drive(track_a, 0.0, 0.1, 15.0, ffc=ffc)
    assert abs(rover.v_s) < 1e-4
    np.testing.assert_allclose(rover.slip, rover.slip[0], rtol=1e-6)
    assert rover.slip[0] > 0.0  # every wheel drives in its own rolling direction
    # the inner side's wheels turn backward as fast as the outer ones turn forward
    np.testing.assert_allclose(rover.omega[:2], -rover.omega[2:], rtol=1e-6)
    assert 0.0 < rover.w_s < 0.1


@pytest.mark.parametrize(("u_sv", "u_sw", "z0"), [
    (0.1, 0.0, 1.0),  # firm ground: the grousers pull at negative slip (ground outruns rim)
    (0.1, 0.0, 3.4),  # in the first trap: driving slip about 0.15
    (0.0, 0.4, 1.0),  # turning on the spot: both sides slip, one of them driving backward
    (0.05, -0.3, 7.0),  # turning right into the second trap
])
def test_wheel_slip_is_rim_minus_ground_over_the_larger(track_a, u_sv, u_sw, z0):
    """Each wheel's reported slip from the state by hand: rim speed r w_i, ground speed
    ``v - w_s b`` on the right, ``v + w_s b`` on the left (eq 4 with w_s positive right)."""
    rover, _ = drive(track_a, u_sv, u_sw, 3.0, z0=z0)
    b, r = rover.half_track_m, rover.radius_m
    ground = [rover.v_s - b * rover.w_s] * 2 + [rover.v_s + b * rover.w_s] * 2
    want = [_slip_by_hand(r * w, g) for w, g in zip(rover.omega, ground, strict=True)]
    np.testing.assert_allclose(rover.slip, want, rtol=1e-12, atol=1e-15)


def test_rover_constants_from_the_config(track_a):
    """rover.toml: 10 kg on the Moon over four wheels; track width 0.5 m, so b = 0.25 m."""
    rover = Rover(load_rover_params(), track_a, np.random.default_rng(0))
    assert rover.wheel_load_N == pytest.approx(10.0 * 1.62 / 4.0)
    assert rover.half_track_m == pytest.approx(0.25)
    assert rover.soil.phi_rad > 0 and rover.wheel.radius_m == rover.radius_m


def test_wheel_and_soil_may_be_given_as_paths(track_a):
    from delaycomp.config import packaged_config

    params = load_rover_params().model_copy(
        update={"wheel": str(packaged_config("wheels", "rashid.toml")),
                "soil": str(packaged_config("soils", "lunar.toml"))})
    rover = Rover(params, track_a, np.random.default_rng(0))
    assert rover.wheel == Rover(load_rover_params(), track_a, np.random.default_rng(0)).wheel


def test_reset_puts_the_rover_at_rest(track_a):
    rover, _ = drive(track_a, 0.1, 0.2, 3.0, z0=3.4)  # slipping in a trap
    assert np.any(rover.slip_hat != 0.0)
    rover.reset(*track_a.point_at(1.0))
    assert np.all(rover.state[3:] == 0.0) and rover.pose == track_a.point_at(1.0)
    assert np.all(rover.slip_hat == 0.0) and np.all(rover.omega_cmd == 0.0)
    assert (rover.measured.v_s, rover.measured.w_s) == (0.0, 0.0)
    assert np.all(rover.wheel_out[:4] == 0.0)
    np.testing.assert_allclose(rover.phi_rad, track_a.spec.phi_base_rad, atol=1e-12)


def test_measurement_noise_and_slip_estimate_by_hand(track_a):
    """v_meas = v_s + sigma_v n1, w_meas = w_s + sigma_w n2 (n from the rover's generator);
    each side's slip estimate moves a = dt / (tau + dt) towards 1 - ground / rim, with ground
    ``v - b w`` (right) or ``v + b w`` (left) and rim the mean of that side's wheels."""
    params = load_rover_params()
    ffc = params.ffc
    rover, _ = drive(track_a, 0.1, 0.05, 3.0, z0=1.0)  # firm ground: estimates not clipped
    rover.rng = np.random.default_rng(11)
    noise = np.random.default_rng(11).standard_normal(2)
    before = rover.slip_hat.copy()
    m = rover.step(*rover.saturate(0.1, 0.05), 0.1)
    assert m.v_s == pytest.approx(rover.v_s + ffc.velocity_noise_mps * noise[0], abs=1e-15)
    assert m.w_s == pytest.approx(rover.w_s + ffc.yaw_rate_noise_radps * noise[1], abs=1e-15)
    b, r, om = rover.half_track_m, rover.radius_m, rover.omega
    a = 0.1 / (ffc.slip_estimate_time_constant_s + 0.1)
    for side, ground, rim in ((0, m.v_s - b * m.w_s, 0.5 * r * (om[0] + om[1])),
                              (1, m.v_s + b * m.w_s, 0.5 * r * (om[2] + om[3]))):
        s = 1.0 - ground / rim
        assert abs(s) < ffc.max_slip_compensated
        assert rover.slip_hat[side] == pytest.approx(before[side] + a * (s - before[side]))


def test_ffc_divides_each_side_by_its_own_slip(track_a):
    rover = Rover(load_rover_params(), track_a, np.random.default_rng(0))
    rover.slip_hat[:] = (0.2, 0.1)  # right, left
    b, r = rover.half_track_m, rover.radius_m
    right, left = (0.06 - b * 0.2) / 0.8 / r, (0.06 + b * 0.2) / 0.9 / r  # below 1.3 rad/s
    np.testing.assert_allclose(rover.wheel_speed_commands(0.06, 0.2),
                               [right, right, left, left])


def test_a_wheel_whose_rim_speed_crosses_zero_in_a_trap_does_not_throw_the_rover():
    # Operator 5 turning on track C's sand at 0.02 m/s, the left wheels commanded to just above
    # 0 while they still turn slightly backward (state of a logged closed-loop run, 150.7 s):
    # the drawbar pull's jump when their rolling direction flips gave the implicit step a
    # Jacobian of the wrong sign, and the rover left at 45 m/s (safe speed 0.1 m/s).
    from delaycomp.sim.rover import _rover_tick
    from delaycomp.sim.tracks import load_track

    rover = Rover(load_rover_params(), load_track("C"), np.random.default_rng(0), ffc=False)
    rover.reset(4.58421238502277, -4.0041700985131, -1.30742387260371)
    rover.state[3:] = [0.02321215046596422, 0.09353139874132048, 1.299999999999999,
                       1.299999999999999, -0.015637801716865428, -0.015637801716865428]
    n_sub = round(0.1 * rover.params.integration.rate_hz)
    # wheel commands 1.3 rad/s right, 0.003 rad/s left (the FFC off)
    b, r = rover.half_track_m, rover.radius_m
    v_right, v_left = 1.3 * r, 0.003 * r
    u_sv, u_sw = 0.5 * (v_right + v_left), (v_left - v_right) / (2.0 * b)
    for _ in range(20):
        _rover_tick(rover.state, rover.slip_hat, rover.omega_cmd, u_sv, u_sw, np.zeros(2), 0.1,
                    n_sub, rover._q, rover._p, *rover._tabs, rover._grid, *rover._field_args(),
                    rover.wheel_out, rover._meas)
        np.testing.assert_allclose(rover.omega_cmd, [1.3, 1.3, 0.003, 0.003], rtol=1e-12)
        assert abs(rover.v_s) < 0.1 and abs(rover.w_s) < 0.5


def test_a_new_rover_reports_rest_and_five_contact_rows_per_wheel(track_a):
    """Before its first step the sensors read zero; the contact state (logged each tick) is
    slip, drawbar pull, torque, sinkage and friction angle of each of the four wheels."""
    rover = Rover(load_rover_params(), track_a, np.random.default_rng(0))
    assert (rover.measured.v_s, rover.measured.w_s) == (0.0, 0.0)
    assert rover.wheel_out.shape == (5, 4)


def test_each_sides_slip_estimate_takes_the_mean_rim_speed_of_its_own_wheels(track_a):
    """Front and rear wheels of a side at different speeds: rim = r (omega_front +
    omega_rear) / 2 per side (FR, RR right; FL, RL left), slip 1 - ground / rim."""
    params = load_rover_params()
    rover = Rover(params, track_a, np.random.default_rng(0))
    rover.state[5:9] = (1.0, 0.6, 0.2, 1.4)  # rad/s: FR, RR, FL, RL
    b, r = rover.half_track_m, rover.radius_m
    v, w, dt = 0.08, 0.1, 0.1  # slips 0.3125 right, -0.3125 left: inside the clip
    rover._update_slip_estimate(v, w, dt)
    a = dt / (params.ffc.slip_estimate_time_constant_s + dt)
    right = 1.0 - (v - b * w) / (0.5 * r * (1.0 + 0.6))
    left = 1.0 - (v + b * w) / (0.5 * r * (0.2 + 1.4))
    assert max(abs(right), abs(left)) < params.ffc.max_slip_compensated
    np.testing.assert_allclose(rover.slip_hat, [a * right, a * left], rtol=1e-12)


def test_paper_slip_is_computed_in_double_whatever_the_input_precision():
    s = np.float32(0.3)
    assert paper_slip(s).dtype == np.float64
    assert paper_slip(s) == float(s) / (1.0 - float(s))


def test_the_friction_under_each_wheel_is_read_around_the_rovers_own_position(tmp_path):
    """On a fresh track (no friction tiles prepared yet: a copy of track A's file, which no
    other test loads) the rover placed at a pose away from the diagonal and from its heading's
    value reads phi under each wheel (body frame: x forward, y left; FR, RR, FL, RL) as the
    track itself gives it there (an unprepared tile would raise)."""
    from delaycomp.config import packaged_config

    copy = tmp_path / "A.toml"
    copy.write_text(packaged_config("tracks", "A.toml").read_text())
    x, y, h = 10.0, 0.3, 2.0
    rover = Rover(load_rover_params(), load_track(copy), np.random.default_rng(0))
    rover.reset(x, y, h)
    reference = load_track("A")
    b, a = rover.half_track_m, 0.5 * rover.params.chassis.wheelbase_m
    want = [reference.phi_under(x + math.cos(h) * ax * a - math.sin(h) * sy * b,
                                y + math.sin(h) * ax * a + math.cos(h) * sy * b)
            for ax, sy in ((1, -1), (-1, -1), (1, 1), (-1, 1))]
    np.testing.assert_allclose(rover.phi_rad, want, rtol=1e-12)


def test_the_sensor_noise_is_the_generators_stream_step_by_step(track_a):
    """The measurement's two normal draws a step are the generator's stream in order, across
    the blocks the rover asks for at once, over a reset, and from a generator put in place."""
    params = load_rover_params()
    sigma_v = params.ffc.velocity_noise_mps
    rover = Rover(params, track_a, np.random.default_rng(5))
    rover.reset(*track_a.point_at(1.0))
    stream = np.random.default_rng(5)
    for k in range(150):  # past two blocks of draws, a reset between them
        if k == 100:
            rover.reset(*track_a.point_at(1.0))
        m = rover.step(*rover.saturate(0.05, 0.0), 0.1)
        assert m.v_s == pytest.approx(rover.v_s + sigma_v * stream.standard_normal(2)[0],
                                      abs=1e-15)
    rover.rng, stream = np.random.default_rng(9), np.random.default_rng(9)
    m = rover.step(*rover.saturate(0.05, 0.0), 0.1)
    assert m.v_s == pytest.approx(rover.v_s + sigma_v * stream.standard_normal(2)[0], abs=1e-15)
