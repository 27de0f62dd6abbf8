"""Episodes, the renderer's frames and the daemon's configuration."""

import math

import numpy as np
import pytest

from pourit_train.render import render_frame

from pourit_sim import world
from pourit_sim.config import SimConfig
from pourit_sim.render import FrameRenderer, render_mask


def test_episodes_are_repeatable_and_differ_by_index():
    cfg = SimConfig()
    a, b = world.make_episode(5, "random", 3, cfg), world.make_episode(5, "random", 3, cfg)
    assert a.summary() == b.summary()
    assert np.array_equal(a.base.source_t_base, b.base.source_t_base)
    assert world.make_episode(5, "random", 4, cfg).summary() != a.summary()


def test_designed_offset_is_where_the_onset_stream_lands():
    cfg = SimConfig()
    for sc in ("static", "linear"):
        ep = world.make_episode(7, sc, 2, cfg)
        t_on = ep.profile.times[1] + 1e-3  # just past the threshold
        tr = world.observe(ep, world.State(t=t_on, arm=world.physics.Arm()))
        assert tr.flow.pouring
        # 1 ms into the pour the stream is the onset stream; the offset is to the mouth at t = 0
        expect = ep.target_xy0 + ep.offset
        assert tr.landing.point[:2] == pytest.approx(expect, abs=2e-4)
        assert np.linalg.norm(ep.offset) <= cfg.scene.offset_mouth_radii[1] * ep.mouth_radius + 1e-12


def test_the_arm_translates_the_stream():
    cfg = SimConfig()
    ep = world.make_episode(2, "static", 0, cfg)
    s = world.State(t=4.0, arm=world.physics.Arm())
    moved = world.State(t=4.0, arm=world.physics.Arm(p=(0.03, -0.02)))
    a, b = world.observe(ep, s), world.observe(ep, moved)
    assert b.landing.point - a.landing.point == pytest.approx([0.03, -0.02, 0.0], abs=1e-12)


def test_pouring_rotates_about_the_lip():
    cfg = SimConfig()
    ep = world.make_episode(2, "static", 0, cfg)
    for t in (0.0, 1.0, 3.0, 6.0):
        tr = world.observe(ep, world.State(t=t, arm=world.physics.Arm()))
        lip = tr.base_from_source[:3, :3] @ ep.lip_obj + tr.base_from_source[:3, 3]
        assert lip == pytest.approx(ep.lip_world0, abs=1e-12)
        assert tr.landing.lip[2] == pytest.approx(ep.mouth_z + ep.drop, abs=2e-3)


def test_unknown_scenario_is_named():
    with pytest.raises(ValueError, match="'circle'"):
        world.make_episode(1, "circle", 0, SimConfig())


@pytest.mark.parametrize("scenario,seed", [("linear", 1), ("random", 2), ("static", 3)])
def test_fast_renderer_is_the_renderer_byte_for_byte(scenario, seed):
    """Several frames of an episode (the target moving in linear/random), before and while
    pouring, with and without the camera effects: FrameRenderer's bytes are render_frame's."""
    cfg = SimConfig()
    ep = world.make_episode(seed, scenario, 1, cfg)
    fr = FrameRenderer(ep.base, ep.style)
    s = world.initial_state(ep)
    pouring = []
    for i, t in enumerate((0.2, 0.9, 1.6, 2.4, 3.5, 5.0)):
        s = world.advance(ep, s, t)
        p = world.scene_params(ep, world.observe(ep, s))
        effects = i % 3 != 2
        ref = render_frame(p, ep.style, np.random.default_rng(11 + i), effects)
        rng = np.random.default_rng(11 + i)
        fast = fr.render(p, rng, effects)
        assert np.array_equal(ref[0], fast[0]) and np.array_equal(ref[1], fast[1]), (scenario, t, effects)
        assert np.array_equal(render_mask(p)[0], ref[1])
        # the effects generator is left where render_frame leaves it
        ref_rng = np.random.default_rng(11 + i)
        render_frame(p, ep.style, ref_rng, effects)
        assert rng.bit_generator.state == ref_rng.bit_generator.state
        pouring.append(p.pouring)
    assert pouring[0] is False and any(pouring)
    if scenario != "static":
        assert not np.array_equal(world.observe(ep, s).target_xy, ep.target_xy0)


def test_fast_renderer_refuses_another_camera():
    cfg = SimConfig()
    ep = world.make_episode(1, "static", 0, cfg)
    fr = FrameRenderer(ep.base, ep.style)
    p = world.scene_params(ep, world.observe(ep, world.initial_state(ep)))
    p.base_from_camera = p.base_from_camera.copy()
    p.base_from_camera[0, 3] += 0.01
    with pytest.raises(ValueError, match="camera"):
        fr.render(p, np.random.default_rng(0))


def test_robot_toml_holds_the_simulated_cell():
    from pourit_sim.config import tomllib

    from pourit_sim.runner import episode_robot_toml

    cfg = SimConfig()
    ep = world.make_episode(1, "static", 0, cfg)
    t = tomllib.loads(episode_robot_toml(ep, cfg))
    assert t["camera"]["fx"] == ep.base.K[0, 0] and t["camera"]["width"] == 480
    assert np.array(t["hand_eye"]["base_from_camera"]) == pytest.approx(ep.base_from_camera, abs=0)
    assert t["source"]["neck_point_m"] == pytest.approx(list(ep.lip_obj), abs=0)
    assert t["target"]["mouth_center_m"] == [0.0, 0.0, ep.base.target.height / 2]
    assert t["target"]["mouth_radius_m"] == ep.mouth_radius
    # by default the daemon's own [control] gains: nothing overridden
    assert t["control"] == {}
    tuned = cfg.replace(control={"kp": 3, "max_speed_m_s": 0.1, "feedback_timeout_ms": 150})
    c = tomllib.loads(episode_robot_toml(ep, tuned))["control"]
    assert c == {"kp": 3.0, "max_speed_m_s": 0.1, "feedback_timeout_ms": 150} and isinstance(c["kp"], float)
    assert "pose_health" not in t  # the daemon's own limits
    scaled = tomllib.loads(episode_robot_toml(ep, cfg.replace(daemon={"pose_health_reference_hz": 20.0}, camera={"rate_hz": 10.0})))
    assert scaled["pose_health"]["max_mean_translation_m"] == pytest.approx(0.02)
    assert scaled["pose_health"]["max_mean_rotation_deg"] == pytest.approx(20.0)
    # the daemon's mouth (target pose x mouth_center_m) is the simulated mouth
    tr = world.observe(ep, world.initial_state(ep))
    mouth = tr.base_from_target[:3, :3] @ np.array(t["target"]["mouth_center_m"]) + tr.base_from_target[:3, 3]
    assert mouth == pytest.approx(tr.mouth_center, abs=1e-12)
    assert math.isclose(tr.mouth_radius, t["target"]["mouth_radius_m"])


def test_the_daemon_runs_the_shipped_model(monkeypatch):
    """The simulator's default model is the one config/robot.toml ships (int8); POURIT_MODEL picks another."""
    from pourit_sim.config import tomllib
    from pourit_sim.daemon import DEFAULT_MODEL, model_path
    from pourit_sim.messages import REPO

    shipped = tomllib.loads((REPO / "config/robot.toml").read_text())["model"]["path"]
    assert DEFAULT_MODEL.resolve() == (REPO / "config" / shipped).resolve()
    assert DEFAULT_MODEL.name == "pourit-lite0.int8.onnx"
    monkeypatch.delenv("POURIT_MODEL", raising=False)
    assert model_path() == DEFAULT_MODEL
    monkeypatch.setenv("POURIT_MODEL", str(REPO / "models/pourit-lite0.onnx"))
    assert model_path().name == "pourit-lite0.onnx"
