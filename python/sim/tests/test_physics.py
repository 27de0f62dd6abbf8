"""The physics against analytic ground truth: the mouth's disc intersection, the arm's
acceleration-limited response with latency and timeout, the renderer's flow model, the flow
volume integral, the ballistic landing point, and the target motions."""

import math

import numpy as np
import pytest

from pourit_sim import physics as P

G = 9.81


# -- the mouth
def test_lens_area_limits_and_the_equal_circle_formula():
    assert P.lens_area(0.1, 0.01, 0.02) == 0.0
    assert P.lens_area(0.0, 0.01, 0.02) == pytest.approx(math.pi * 0.01**2)
    assert P.lens_area(0.005, 0.01, 0.02) == pytest.approx(math.pi * 0.01**2)  # contained
    r, d = 0.01, 0.006
    exact = 2 * r * r * math.acos(d / (2 * r)) - 0.5 * d * math.sqrt(4 * r * r - d * d)
    assert P.lens_area(d, r, r) == pytest.approx(exact, rel=1e-12)
    # symmetric in the radii
    assert P.lens_area(0.015, 0.01, 0.02) == pytest.approx(P.lens_area(0.015, 0.02, 0.01), rel=1e-12)


def test_inside_fraction_is_one_half_for_a_small_stream_on_the_rim():
    # a stream much thinner than the mouth, centred on the rim: the rim is nearly straight there
    assert P.inside_fraction(0.05, 1e-4, 0.05) == pytest.approx(0.5, abs=1e-3)
    fr = [P.inside_fraction(d, 0.003, 0.04) for d in np.linspace(0.0, 0.05, 40)]
    assert fr[0] == 1.0 and fr[-1] == 0.0 and all(a >= b for a, b in zip(fr, fr[1:]))


def test_lens_area_rejects_a_bad_radius():
    with pytest.raises(ValueError, match="r1=0"):
        P.lens_area(0.0, 0.0, 1.0)


# -- the arm
LIM = P.ArmLimits(latency_s=0.05, max_speed_m_s=0.15, max_accel_m_s2=1.0, command_timeout_s=0.25, workspace_radius_m=1.0)


def test_ramp_is_the_trapezoid():
    p, v = P.ramp(np.zeros(2), np.zeros(2), np.array([0.1, 0.0]), 1.0, 0.05)  # still accelerating
    assert p == pytest.approx([0.5 * 1.0 * 0.05**2, 0]) and v == pytest.approx([0.05, 0])
    p, v = P.ramp(np.zeros(2), np.zeros(2), np.array([0.1, 0.0]), 1.0, 0.3)  # reaches 0.1 at 0.1 s
    assert p == pytest.approx([0.1**2 / 2 + 0.1 * 0.2, 0]) and v == pytest.approx([0.1, 0])


def test_arm_executes_after_its_latency_with_limited_acceleration():
    arm = P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM)
    arm2 = P.arm_advance(arm, 0.0, 0.2, LIM)
    # moving for 0.15 s: 0.1 s accelerating to 0.1 m/s, then 0.05 s at 0.1 m/s
    assert arm2.p[0] == pytest.approx(0.005 + 0.005, abs=1e-12)
    assert arm2.v == pytest.approx((0.1, 0.0))
    assert P.arm_advance(arm, 0.0, 0.05, LIM).p == pytest.approx((0.0, 0.0))


def test_arm_integration_does_not_depend_on_the_step():
    arm = P.arm_command(P.Arm(), 0.0, (0.08, -0.03), LIM)
    arm = P.arm_command(arm, 0.12, (-0.02, 0.05), LIM)
    one = P.arm_advance(arm, 0.0, 0.6, LIM)
    many = arm
    for k in range(120):
        many = P.arm_advance(many, k * 0.005, (k + 1) * 0.005, LIM)
    assert many.p == pytest.approx(one.p, abs=1e-12) and many.v == pytest.approx(one.v, abs=1e-12)


def test_arm_clips_to_its_speed_limit():
    arm = P.arm_command(P.Arm(), 0.0, (1.0, 0.0), LIM)
    a = P.arm_advance(arm, 0.0, 0.249, LIM)
    assert a.v == pytest.approx((0.15, 0.0))
    # 0.15 s of ramp (0.01125 m) then 0.049 s at the limit
    assert a.p[0] == pytest.approx(0.15**2 / 2 + 0.15 * (0.199 - 0.15), abs=1e-12)


def test_arm_brakes_when_commands_stop():
    arm = P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM)
    a = P.arm_advance(arm, 0.0, 1.0, LIM)
    # executing from 0.05 s, times out at 0.05 + 0.25 s, then brakes at 1 m/s^2 for 0.1 s
    d_run = 0.005 + 0.1 * (0.25 - 0.1)
    assert a.v == pytest.approx((0.0, 0.0), abs=1e-15)
    assert a.p[0] == pytest.approx(d_run + 0.1**2 / 2, abs=1e-12)


def test_a_hold_is_a_zero_command():
    arm = P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM)
    arm = P.arm_command(arm, 0.15, (0.0, 0.0), LIM)  # HOLD arrives at 0.15, executes at 0.2
    a = P.arm_advance(arm, 0.0, 1.0, LIM)
    assert a.p[0] == pytest.approx(0.005 + 0.1 * 0.05 + 0.005, abs=1e-12)


def test_arm_stops_at_the_commands_deadline_plus_its_latency():
    # a command arriving at 0 with deadline 0.12 s: executes from 0.05 to 0.12 + 0.05 s, then brakes
    a = P.arm_advance(P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM, until=0.12), 0.0, 1.0, LIM)
    assert a.v == pytest.approx((0.0, 0.0), abs=1e-15)
    assert a.p[0] == pytest.approx(0.1 * (0.17 - 0.05), abs=1e-12)  # ramp up and down at the same rate
    # a deadline past the arm's own timeout: the timeout stops it (0.05 + 0.25 s)
    b = P.arm_advance(P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM, until=5.0), 0.0, 1.0, LIM)
    assert b.p[0] == pytest.approx(0.1 * 0.25, abs=1e-12)


def test_a_command_after_a_timeout_executes():
    # the first command times out at 0.3 s; the second starts at 0.5 s and runs its own 0.25 s
    # (it used to be cancelled with the first one's expiry)
    arm = P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM)
    arm = P.arm_command(arm, 0.45, (0.1, 0.0), LIM)
    a = P.arm_advance(arm, 0.0, 1.0, LIM)
    assert a.p[0] == pytest.approx(2 * 0.1 * 0.25, abs=1e-12)
    stepped = P.arm_advance(P.arm_command(P.arm_advance(P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM), 0.0, 0.45, LIM),
                                          0.45, (0.1, 0.0), LIM), 0.45, 1.0, LIM)
    assert stepped.p == pytest.approx(a.p, abs=1e-12)


def test_commands_executing_at_the_same_instant_the_later_given_wins():
    arm = P.arm_command(P.Arm(), 0.0, (0.1, 0.0), LIM)
    arm = P.arm_command(arm, 0.0, (-0.1, 0.0), LIM)
    assert P.arm_advance(arm, 0.0, 0.2, LIM).v == pytest.approx((-0.1, 0.0))


def test_arm_stays_in_its_workspace():
    lim = P.ArmLimits(0.0, 0.15, 1.0, 10.0, 0.05)
    a = P.arm_advance(P.arm_command(P.Arm(), 0.0, (0.1, 0.0), lim), 0.0, 2.0, lim)
    assert np.linalg.norm(a.p) == pytest.approx(0.05) and a.v[0] <= 1e-12


def test_arm_rejects_time_running_backwards():
    with pytest.raises(ValueError, match="backwards"):
        P.arm_advance(P.Arm(), 1.0, 0.5, LIM)


# -- the pour
def test_flow_is_the_renderers_sequence_model():
    from pourit_train.sequence import sequence_frame_params, sequence_plan

    plan, _ = sequence_plan(seed=4, duration=8.0)
    for ts in (2.0, 2.9, 3.5, 6.5, 7.2):
        p, tilt = sequence_frame_params(plan, ts)
        f = P.flow(tilt, plan["tilt_pour"], plan["tilt_max"], plan["base"].v0, plan["base"].w0, 0.05)
        assert f.pouring == p.pouring
        if p.pouring:
            assert f.v0 == pytest.approx(p.v0, rel=1e-12) and f.w0 == pytest.approx(p.w0, rel=1e-12)
            assert f.q == pytest.approx(math.pi / 4 * p.w0**2 * p.v0, rel=1e-12)


def test_pour_profile_keyframes_and_easing():
    prof = P.PourProfile.build(math.radians(50), math.radians(100), math.radians(8), 0.5, 0.5, 0.05, 2.0, 3.0, 1.0, 0.3)
    assert prof.duration == pytest.approx(7.3)
    assert prof.tilt(0.0) == pytest.approx(math.radians(42))
    assert prof.tilt(0.5) == pytest.approx(math.radians(50))
    assert prof.tilt(3.0) == pytest.approx(math.radians(100))
    assert prof.tilt(2.0) == pytest.approx(math.radians(52.5) + (math.radians(100) - math.radians(52.5)) * 0.5)
    assert prof.full_flow_interval == pytest.approx((3.0, 6.0))


def test_poured_volume_is_the_flow_integral():
    """A cosine-eased tilt from the threshold to full flow over T: with sqrt(f) = sin(theta),
    integral Q dt = Q_full (2T/pi) (1/4) integral_0^(pi/2) (sin + 2 sin^2 + sin^3) = Q_full (T/2pi) (5/3 + pi/2)
    (v0_floor negligible)."""
    import dataclasses

    from pourit_sim import world
    from pourit_sim.config import SimConfig

    cfg = SimConfig()
    ep = world.make_episode(3, "static", 0, cfg)
    T = 2.0
    prof = P.PourProfile(times=(0.0, T), tilts=(ep.profile.tilt_pour, ep.profile.tilt_max), tilt_pour=ep.profile.tilt_pour,
                         tilt_max=ep.profile.tilt_max)
    ep = dataclasses.replace(ep, profile=prof, v0_floor=1e-9)
    s = world.advance(ep, world.initial_state(ep), T)
    q_full = math.pi / 4 * ep.w0_full**2 * ep.v0_full
    assert s.poured_m3 == pytest.approx(q_full * T / (2 * math.pi) * (5 / 3 + math.pi / 2), rel=1e-5)
    assert s.inside_m3 + s.spilled_m3 == pytest.approx(s.poured_m3, rel=1e-12)


def test_constant_flow_fully_inside_and_fully_outside():
    import dataclasses

    from pourit_sim import world
    from pourit_sim.config import SimConfig

    ep = world.make_episode(3, "static", 0, SimConfig().replace(scene={"offset_mouth_radii": (0.0, 0.0)}))
    th = ep.profile.tilt_max
    prof = P.PourProfile(times=(0.0, 1.0), tilts=(th, th), tilt_pour=ep.profile.tilt_pour, tilt_max=th)
    ep = dataclasses.replace(ep, profile=prof)
    tr = world.observe(ep, world.initial_state(ep))
    s = world.advance(ep, world.initial_state(ep), 1.0)
    assert s.poured_m3 == pytest.approx(tr.flow.q * 1.0, rel=1e-12)
    # nothing moves: the spilled share is the cross-section's share outside the mouth
    assert s.spilled_m3 == pytest.approx(tr.flow.q * (1.0 - tr.inside_fraction), rel=1e-9, abs=1e-18)
    # the same pour 20 cm to the side lands outside
    far = dataclasses.replace(ep, lip_world0=ep.lip_world0 + np.array([0.0, 0.2, 0.0]))
    s = world.advance(far, world.initial_state(far), 1.0)
    assert s.spilled_m3 == pytest.approx(s.poured_m3, rel=1e-12)


# -- the stream
def test_vertical_drop_lands_after_sqrt_2h_over_g():
    pt, t, vel = P.ballistic_crossing(np.array([0.3, 0.1, 1.0]), np.zeros(3), 0.8)
    assert t == pytest.approx(math.sqrt(2 * 0.2 / G)) and pt == pytest.approx([0.3, 0.1, 0.8])
    assert vel[2] == pytest.approx(-G * t)
    assert P.ballistic_crossing(np.array([0, 0, 0.5]), np.zeros(3), 0.8) is None


def test_landing_equals_the_renderers_stream_curve():
    from pourit_train.scene import stream_curve

    from pourit_sim import world
    from pourit_sim.config import SimConfig

    ep = world.make_episode(2, "static", 1, SimConfig())
    for t in (1.0, 2.0, 4.0):
        s = world.advance(ep, world.initial_state(ep), t)
        tr = world.observe(ep, s)
        p = world.scene_params(ep, tr)
        p.wobble_amp = 0.0
        p.target_xy = p.target_xy + 1.0  # keep the renderer's stream from stopping at the target
        st = stream_curve(p, tr.base_from_source, dt=0.0001)
        pts, z = st["points"], ep.mouth_z
        i = int(np.argmax(pts[:, 2] < z))
        a, b = pts[i - 1], pts[i]
        cross = a + (b - a) * (a[2] - z) / (a[2] - b[2])
        assert tr.landing.point == pytest.approx(cross, abs=2e-6)
        j = i - 1 + (a[2] - z) / (a[2] - b[2])
        r_curve = np.interp(j, np.arange(len(st["radius"])), st["radius"])
        assert tr.landing.radius == pytest.approx(r_curve, rel=1e-3)


# -- the target
def test_linear_target_moves_at_its_velocity():
    m = P.TargetMotion("linear", velocity=(0.02, -0.01))
    assert m.offset(3.0) == pytest.approx([0.06, -0.03])
    assert m.velocity_at(1.0) == pytest.approx([0.02, -0.01])


def test_random_target_starts_at_rest_point_and_has_its_rms_speed():
    m = P.random_motion(np.random.default_rng(0), 0.02, (0.1, 0.5), 3)
    assert m.offset(0.0) == pytest.approx([0.0, 0.0], abs=1e-15)
    t = np.linspace(0, 2000, 400001)
    v = np.array([m.velocity_at(x) for x in t[::50]])
    assert np.sqrt((v**2).sum(1).mean()) == pytest.approx(0.02, rel=0.05)
    h = 1e-6
    assert (m.offset(1.3 + h) - m.offset(1.3 - h)) / (2 * h) == pytest.approx(m.velocity_at(1.3), rel=1e-6)


def test_target_motion_rejects_an_unknown_kind():
    with pytest.raises(ValueError, match="'wobbly'"):
        P.TargetMotion("wobbly")
