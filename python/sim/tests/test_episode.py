"""The lockstep loop against a scripted daemon (no Zenoh, no binaries): which stamp a command
must carry, when the arm executes it (perception latency + arm latency, analytic), missed
commands, HOLDs, and the recorded session."""

import json
import time

import numpy as np
import pytest

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from pourit_sim import messages as M
from pourit_sim import world
from pourit_sim.config import SimConfig
from pourit_sim.episode import Events, n_frames, run_lockstep, run_realtime, stamp_of
from pourit_sim.link import Received

SHORT = {"approach_s": 0.2, "aim_s": 0.1, "ramp_s": 0.3, "hold_s": 0.5, "return_s": 0.2, "settle_s": 0.1}


def cfg_short(**sections):
    # 10 Hz and a fixed latency: the expected values below are analytic for them
    return SimConfig().replace(pour=SHORT, camera={"oracle_picture": "mask", "rate_hz": 10.0}, perception={"latency": "fixed"},
                               link={"command_wait_s": 0.2, "feedback_wait_s": 0.0}, **sections)


class ScriptedLink:
    """Answers every image with ``answer(stamp_ns)`` (a Command's bytes, or None for silence)."""

    def __init__(self, answer):
        self.answer = answer
        self.inbox = []
        self.put_log = []

    def put_clock(self, stamp_ns):
        self.put_log.append("clock")
        self.clock_ns = stamp_ns

    def put(self, kind, payload):
        self.put_log.append(kind)
        if kind == "image":
            stamp = CompressedImage.FromString(payload).timestamp.ToNanoseconds()
            b = self.answer(stamp)
            if b is not None:
                self.inbox.append(Received("command", time.monotonic(), b, M.decode_command(b)))

    def wait_for(self, pred, timeout_s):
        return any(pred(r) for r in self.inbox)

    def take(self):
        out, self.inbox = self.inbox, []
        return out


LIFETIME_NS = 200_000_000  # the daemon's control.command_lifetime_ms default


def command(stamp, mode="TRACK", v=(0.0, 0.0), reason=0, invalid=0, lifetime_ns=LIFETIME_NS):
    """A Command as the daemon sends it: deadline_ns = stamp_ns + the lifetime (0: no deadline
    field, a daemon from before it; the arm's gate refuses those)."""
    C = M.pourit_classes()["Command"]
    c = C(stamp_ns=stamp, frame_id="base", mode=1 if mode == "TRACK" else 2, hold_reason=reason, invalid_feedback_reason=invalid,
          deadline_ns=stamp + lifetime_ns if lifetime_ns is not None else 0)
    c.velocity_base_xy.x, c.velocity_base_xy.y = v
    return c.SerializeToString()


def no_rejections(**nonzero) -> dict:
    return {r: nonzero.get(r, 0) for r in ("malformed", "no_deadline", "lifetime_too_long", "daemon_lost", "expired", "older")}


def test_constant_command_moves_the_arm_as_the_latencies_say():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    v = 0.01
    res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s, v=(v, 0.0))))
    L = cfg.perception.latency_s + cfg.robot.latency_s
    a = cfg.robot.max_accel_m_s2
    assert res["arm_final_m"][0] == pytest.approx(v * (ep.duration - L) - v * v / (2 * a), abs=1e-12)
    assert res["arm_final_m"][1] == pytest.approx(0.0, abs=1e-15)
    assert res["commands"] == {"track": n_frames(ep, cfg.camera.rate_hz), "hold": 0} and res["missed_commands"] == 0
    assert res["time_to_first_valid_command_s"] == pytest.approx(-ep.profile.times[1])
    # each command is accepted and acts until stamp + 0.2 + 0.05 s, after the next one (0.1 s later) took over
    assert res["gate"] == {"accepted": n_frames(ep, cfg.camera.rate_hz), "rejected": no_rejections(), "undecodable": 0}


def test_a_command_acts_until_its_deadline_plus_the_arm_latency():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    v = 0.01
    L = cfg.perception.latency_s + cfg.robot.latency_s
    # one TRACK, for frame 0, living 0.1 s: it executes from L = 0.08 s to 0.1 + 0.05 s (ramping up and
    # down at the same acceleration, the arm covers v times that span)
    res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s, v=(v, 0.0), lifetime_ns=100_000_000) if s == stamp_of(0.0) else None))
    assert res["arm_final_m"][0] == pytest.approx(v * (0.1 + cfg.robot.latency_s - L), abs=1e-12)
    # living 1 s, the arm's own command timeout (0.25 s) stops it first
    res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s, v=(v, 0.0), lifetime_ns=1_000_000_000) if s == stamp_of(0.0) else None))
    assert res["arm_final_m"][0] == pytest.approx(v * cfg.robot.command_timeout_s, abs=1e-12)


def test_the_gate_refuses_commands_without_a_deadline_expired_or_too_long_lived():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    n = n_frames(ep, cfg.camera.rate_hz)
    cases = [(None, "no_deadline"),  # a daemon from before deadline_ns
             (20_000_000, "expired"),  # 20 ms to live, 30 ms of perception latency
             (2_000_000_000, "lifetime_too_long")]  # over robot.max_command_lifetime_ms (1 s)
    for life, reason in cases:
        res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s, v=(0.05, 0.0), lifetime_ns=life)))
        assert res["arm_final_m"] == [0.0, 0.0], reason
        assert res["gate"] == {"accepted": 0, "rejected": no_rejections(**{reason: n}), "undecodable": 0}, reason
        assert res["commands"]["track"] == n and res["missed_commands"] == 0  # received, not acted on


def test_silence_is_a_missed_command_and_the_arm_stays_put():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: None))
    assert res["missed_commands"] == n_frames(ep, cfg.camera.rate_hz)
    assert res["arm_final_m"] == [0.0, 0.0]
    assert res["time_to_first_valid_command_s"] is None


def test_commands_for_other_stamps_are_not_executed():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    # a watchdog-like HOLD stamped elsewhere, and a TRACK for a stamp the frame does not have
    res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s + 7, v=(0.05, 0.0))))
    assert res["missed_commands"] == n_frames(ep, cfg.camera.rate_hz) and res["arm_final_m"] == [0.0, 0.0]
    assert res["late_commands"] == n_frames(ep, cfg.camera.rate_hz)


def test_hold_commands_are_counted_by_reason():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    res = run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s, mode="HOLD", reason=3, invalid=1)))
    assert res["hold_reasons"] == {"INVALID_FEEDBACK:NO_LIQUID": n_frames(ep, cfg.camera.rate_hz)}
    assert res["arm_final_m"] == [0.0, 0.0]


def test_inputs_go_out_poses_first_and_the_oracle_mask_before_the_image():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    link = ScriptedLink(lambda s: None)
    run_lockstep(ep, cfg, "oracle", link=link)
    log = link.put_log
    assert log[:5] == ["clock", "target", "source", "mask", "image"]
    assert "calibration" not in log and "tf" not in log  # the daemon's robot.toml has them
    assert log.count("image") == n_frames(ep, cfg.camera.rate_hz)


def test_pose_gap_publishes_no_pose_for_its_frames():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    link = ScriptedLink(lambda s: command(s, mode="HOLD", reason=3, invalid=7))
    res = run_lockstep(ep, cfg, "oracle", link=link, events=Events(pose_gap_at_s=0.5, pose_gap_s=0.3))
    assert res["dropped_poses"] == {"source": 3, "target": 3}
    assert [round(c["t_s"], 3) for c in res["pose_gap"]["during"]] == [0.5, 0.6, 0.7]


def test_open_loop_needs_no_daemon_and_matches_the_world():
    cfg = cfg_short()
    ep = world.make_episode(1, "linear", 2, cfg)
    res = run_lockstep(ep, cfg, "open-loop")
    s = world.advance(ep, world.initial_state(ep), ep.duration)
    assert res["poured_ml"] == pytest.approx(s.poured_m3 * 1e6, rel=1e-9)
    assert res["spilled_ml"] == pytest.approx(s.spilled_m3 * 1e6, rel=1e-9, abs=1e-12)


def test_a_link_is_required_for_closed_loop():
    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    with pytest.raises(ValueError, match="'model' needs a link"):
        run_lockstep(ep, cfg, "model")
    with pytest.raises(ValueError, match="'camera'"):
        run_lockstep(ep, cfg, "camera")


def test_recorded_session_is_format_v1(tmp_path):
    from mcap.reader import make_reader

    from pourit_sim.recorder import SessionRecorder
    from pourit_sim.runner import episode_robot_toml

    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    rec = SessionRecorder(tmp_path / "ep.mcap", episode_robot_toml(ep, cfg), ep.summary(), cfg.as_dict())
    run_lockstep(ep, cfg, "oracle", link=ScriptedLink(lambda s: command(s, v=(0.001, 0.0))), recorder=rec)
    rec.close()
    nf = n_frames(ep, cfg.camera.rate_hz)
    with open(tmp_path / "ep.mcap", "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        topics = {c.topic: (c.message_encoding, summ.schemas[c.schema_id].name) for c in summ.channels.values()}
        counts = {summ.channels[k].topic: v for k, v in summ.statistics.channel_message_counts.items()}
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        gt = []
        times = {}
        for _, ch, msg in r.iter_messages(log_time_order=False):
            assert msg.publish_time == msg.log_time
            times.setdefault(ch.topic, []).append(msg.log_time)
            if ch.topic == "/ground_truth":
                gt.append(M.pourit_classes()["GroundTruth"].FromString(msg.data))
    assert topics["/camera/image"] == ("protobuf", "foxglove.CompressedImage")
    assert topics["/pose/camera_from_source"] == ("protobuf", "foxglove.FrameTransform")
    assert topics["/ground_truth"] == ("protobuf", "pourit.v1.GroundTruth")
    assert topics["/pourit/command"] == ("protobuf", "pourit.v1.Command")
    for t in ("/camera/image", "/camera/mask", "/pose/camera_from_source", "/pose/camera_from_target", "/ground_truth",
              "/pourit/command", "/sim/state"):
        assert counts[t] == nf, t
        assert times[t] == [stamp_of(k / cfg.camera.rate_hz) for k in range(nf)], t
    assert counts["/sim/camera/calibration"] == 1 and counts["/sim/tf/base_from_camera"] == 1
    assert "/camera/calibration" not in counts and "/tf/base_from_camera" not in counts
    assert meta["pourit"]["session_format"] == "1" and meta["pourit"]["producer"] == "pourit-sim"
    assert "[control]" in meta["pourit.config"]["robot.toml"]
    assert json.loads(meta["pourit.sim"]["episode"])["scenario"] == "static"
    pouring = [g.pouring for g in gt]
    assert any(pouring) and not pouring[0]
    g = next(g for g in gt if g.pouring)
    assert g.HasField("landing_point_base") and g.mouth_radius_m == pytest.approx(ep.mouth_radius)
    assert g.landing_point_base.z == pytest.approx(ep.mouth_z)


def test_stamps_are_capture_times():
    assert stamp_of(0.0) == 1_000_000_000 and stamp_of(0.1) == 1_100_000_000
    assert np.diff([stamp_of(k / 10) for k in range(100)]).min() == 100_000_000


def test_watchdog_holds_act_on_simulated_time_and_only_count_on_the_system_clock():
    """With --clock sim the simulator publishes its time before each frame; a watchdog HOLD the
    daemon stamps with that time stops the arm. On the system clock such HOLDs are only counted."""

    class WatchdogLink(ScriptedLink):
        def put_clock(self, stamp_ns):
            super().put_clock(stamp_ns)
            if stamp_ns >= stamp_of(0.5):  # the daemon's watchdog: nothing valid for too long
                b = command(stamp_ns, mode="HOLD", reason=1)
                self.inbox.append(Received("command", time.monotonic(), b, M.decode_command(b)))

    def answer(s):  # TRACK until 0.4 s, then silence
        return command(s, v=(0.02, 0.0)) if s < stamp_of(0.45) else None

    sim = cfg_short()
    ep = world.make_episode(1, "static", 0, sim)
    frames_after = sum(1 for k in range(n_frames(ep, 10.0)) if k / 10.0 >= 0.5 - 1e-9)
    r_sim = run_lockstep(ep, sim, "oracle", link=WatchdogLink(answer))
    system = cfg_short(daemon={"clock": "system"})
    r_sys = run_lockstep(ep, system, "oracle", link=WatchdogLink(answer))
    assert r_sim["watchdog_holds_executed"] == frames_after and r_sim["watchdog_holds"] == frames_after
    assert r_sys["watchdog_holds_executed"] == 0 and r_sys["watchdog_holds"] == 0  # no clock, no watchdog HOLDs here
    # TRACKs act from 0 + L (L = perception 0.03 + arm 0.05 s), the HOLD of 0.5 s at 0.5 + L: the arm
    # ramps up and down at the same acceleration, so it covers v (0.5 - 0) exactly; on the system
    # clock it runs on until its own command timeout after the last TRACK (0.4 s) and goes farther
    v = 0.02
    assert r_sim["arm_final_m"][0] == pytest.approx(v * 0.5, abs=1e-12)
    # On the system clock the last TRACK (0.4 s) acts until its deadline, 0.4 + 0.2 s, plus the arm's
    # 0.05 s: v (0.65 - L). (Before the arm's gate it ran on to its own command timeout, 0.4 + L + 0.25 s.)
    assert r_sys["arm_final_m"][0] == pytest.approx(v * (0.4 + 0.2 + 0.05 - 0.08), abs=1e-12)
    assert r_sim["gate"]["accepted"] == 5 + frames_after and r_sys["gate"]["accepted"] == 5


def test_a_watchdog_hold_and_the_frames_track_for_one_stamp_are_both_accepted():
    """Equal stamps are accepted: the later decision about the same instant acts. The HOLD comes
    first (it answers the clock sample, before the image), so the frame's TRACK moves the arm."""

    class SameStampLink(ScriptedLink):
        def put_clock(self, stamp_ns):
            super().put_clock(stamp_ns)
            b = command(stamp_ns, mode="HOLD", reason=2)
            self.inbox.append(Received("command", time.monotonic(), b, M.decode_command(b)))

    cfg = cfg_short()
    ep = world.make_episode(1, "static", 0, cfg)
    n = n_frames(ep, cfg.camera.rate_hz)
    v = -0.01  # negative: the later command wins a tie by order, not by sorting below the HOLD's 0
    res = run_lockstep(ep, cfg, "oracle", link=SameStampLink(lambda s: command(s, v=(v, 0.0))))
    assert res["gate"]["accepted"] == 2 * n and res["watchdog_holds_executed"] == n
    # both arrive 0.03 s after their stamp: the HOLD's and the TRACK's executions start at the same
    # instant, the TRACK's the later, so the arm moves as under TRACKs alone
    L = cfg.perception.latency_s + cfg.robot.latency_s
    assert res["arm_final_m"][0] == pytest.approx(v * (ep.duration - L) + v * v / (2 * cfg.robot.max_accel_m_s2), abs=1e-12)


def test_realtime_stamps_are_the_wall_clock_and_commands_pass_the_gate():
    """Real time: the stamps are time.time_ns() at the start plus simulated time (the daemon's own
    clock, which stamps its HOLDs before the first image), and every command passes the arm's gate.
    Which commands are in time depends on this machine, so only the sums are checked."""
    cfg = cfg_short().replace(camera={"realtime_rate_hz": 10.0})
    ep = world.make_episode(1, "static", 0, cfg)
    stamps = []

    def answer(s):
        stamps.append(s)
        return command(s, v=(0.01, 0.0))

    link = ScriptedLink(answer)
    # a watchdog HOLD stamped on the daemon's clock before the first image: on the wall clock it is
    # not newer than the frames that follow, so it does not block them as "older"
    b = command(time.time_ns() - 50_000_000, mode="HOLD", reason=1)
    link.inbox.append(Received("command", time.monotonic(), b, M.decode_command(b)))
    t0 = time.time_ns()
    res = run_realtime(ep, cfg, "oracle", link=link)
    t1 = time.time_ns()
    assert stamps and all(t0 <= s <= t1 for s in stamps) and stamps == sorted(stamps)
    g = res["gate"]
    assert g["accepted"] + sum(g["rejected"].values()) == len(stamps) + 1
    assert set(r for r, n in g["rejected"].items() if n) <= {"expired"}
    assert g["accepted"] >= 1 and res["watchdog_holds"] == 1
    assert (res["arm_final_m"][0] > 0) == (g["accepted"] > 1)


def test_the_coasting_what_if_rides_through_perception_holds_after_the_gate():
    """robot.coast_on_perception_gap_s: a HOLD for a perception gap (here NO_LIQUID) within that time
    of the last accepted TRACK keeps the TRACK's velocity, until the HOLD's own deadline."""
    v = 0.02

    def answer(s):  # TRACK up to 0.4 s, then HOLD (invalid feedback: no liquid)
        return command(s, v=(v, 0.0)) if s < stamp_of(0.45) else command(s, mode="HOLD", reason=3, invalid=1)

    off = cfg_short()
    ep = world.make_episode(1, "static", 0, off)
    r_off = run_lockstep(ep, off, "oracle", link=ScriptedLink(answer))
    on = cfg_short(robot={"coast_on_perception_gap_s": 0.2})
    r_on = run_lockstep(ep, on, "oracle", link=ScriptedLink(answer))
    L = off.perception.latency_s + off.robot.latency_s
    # off: the HOLD of 0.5 s stops the arm at 0.5 + L; on: the HOLDs of 0.5 and 0.6 s (within 0.2 s of
    # the TRACK of 0.4 s) coast, the one of 0.7 s stops it at 0.7 + L
    assert r_off["coasted_holds"] == 0 and r_off["arm_final_m"][0] == pytest.approx(v * 0.5, abs=1e-12)
    assert r_on["coasted_holds"] == 2 and r_on["arm_final_m"][0] == pytest.approx(v * 0.7, abs=1e-12)
    assert r_on["gate"] == r_off["gate"] and r_on["gate"]["rejected"] == no_rejections()
