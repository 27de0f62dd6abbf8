"""Pose noise and ADD, the configuration's checks, the bench's statistics and tables."""

import json
import math

import numpy as np
import pytest

from pourit_train.containers import Container

from pourit_sim import messages as M
from pourit_sim.bench import NoiseLevel, parse_levels, plot_sweep, summarize, tables, wilson
from pourit_sim.config import ConfigError, NoiseConfig, SimConfig, config_from_dict, default_toml, load_config
from pourit_sim.noise import PoseNoise, add_metric, container_points, exp_so3

CUP = Container("cup", 0.1, 0.04, 0.5)


# -- ADD
def test_add_of_a_translation_is_its_length():
    pts = container_points(CUP, "y")
    T = np.eye(4)
    T2 = np.eye(4)
    T2[:3, 3] = [0.003, -0.004, 0.0]
    assert add_metric(T, T2, pts) == pytest.approx(0.005, rel=1e-12)


def test_add_of_a_rotation_about_the_axis_is_the_chord():
    """Rotating by alpha about the container's axis moves a point at radius r by 2 r sin(alpha/2)."""
    pts = container_points(CUP, "y")
    a = math.radians(3.0)
    T2 = np.eye(4)
    T2[:3, :3] = exp_so3(np.array([0.0, a, 0.0]))
    r = np.hypot(pts[:, 0], pts[:, 2])
    assert add_metric(np.eye(4), T2, pts) == pytest.approx(2 * math.sin(a / 2) * r.mean(), rel=1e-12)
    ptz = container_points(CUP, "z")
    assert np.hypot(ptz[:, 0], ptz[:, 1]) == pytest.approx(r)


def test_noise_has_its_std_and_correlation():
    n = PoseNoise(NoiseConfig(rotation_deg=2.0, translation_m=0.004), np.random.default_rng(0))
    T = np.eye(4)
    d = np.array([n.apply(T, k * 0.1)[:3, 3] for k in range(4000)])
    assert d.std(0) == pytest.approx([0.004] * 3, rel=0.05)
    assert abs(np.corrcoef(d[1:, 0], d[:-1, 0])[0, 1]) < 0.05
    c = PoseNoise(NoiseConfig(translation_m=0.004, correlation_s=0.5), np.random.default_rng(1))
    d = np.array([c.apply(T, k * 0.1)[:3, 3] for k in range(8000)])
    assert d.std(0) == pytest.approx([0.004] * 3, rel=0.08)
    assert np.corrcoef(d[1:, 0], d[:-1, 0])[0, 1] == pytest.approx(math.exp(-0.1 / 0.5), abs=0.03)


def test_dropout_drops_its_share():
    n = PoseNoise(NoiseConfig(dropout=0.2), np.random.default_rng(2))
    out = [n.apply(np.eye(4), k * 0.1) for k in range(5000)]
    assert sum(o is None for o in out) / 5000 == pytest.approx(0.2, abs=0.02)
    assert all(np.array_equal(o, np.eye(4)) for o in out if o is not None)


def test_quaternion_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = exp_so3(rng.normal(size=3) * 2)
        q = M.quat_from_matrix(R)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0
        assert M.matrix_from_quat(q) == pytest.approx(R, abs=1e-12)


# -- configuration
def test_default_toml_is_the_dataclasses_and_the_shipped_file():
    from pathlib import Path

    from pourit_sim.config import tomllib

    text = default_toml()
    assert config_from_dict(tomllib.loads(text)) == SimConfig()
    shipped = Path(__file__).resolve().parents[1] / "pourit_sim" / "default.toml"
    assert shipped.read_text() == text, "regenerate with `pourit-sim config --out python/sim/pourit_sim/default.toml`"


@pytest.mark.parametrize("doc,msg", [
    ({"robot": {"max_speed_m_s": -1.0}}, "`robot.max_speed_m_s`: must be > 0, got -1.0"),
    ({"robot": {"top_speed": 1.0}}, "`robot.top_speed`: unknown key"),
    ({"robots": {}}, "`robots`: unknown section"),
    ({"scene": {"offset_mouth_radii": [2.0, 1.0]}}, "`scene.offset_mouth_radii`: must have finite low <= high"),
    ({"scene": {"target_shapes": ["tumbler"]}}, "`scene.target_shapes`: 'tumbler' is not a shape"),
    ({"camera": {"image_format": "bmp"}}, "`camera.image_format`: must be one of"),
    ({"success": {"max_spill_fraction": 1.5}}, "`success.max_spill_fraction`: must be in [0,1)"),
    ({"control": {"feedback_timeout_ms": 2.5}}, "`control.feedback_timeout_ms`: must be an integer"),
    ({"pour": {"start_below_deg": 50.0}}, "`pour.start_below_deg`"),
])
def test_bad_values_are_named(doc, msg):
    with pytest.raises(ConfigError) as e:
        config_from_dict(doc)
    assert msg in str(e.value)


def test_load_config_names_a_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.toml")
    p = tmp_path / "c.toml"
    p.write_text("[noise]\nrotation_deg = 2\n")
    assert load_config(p).noise.rotation_deg == 2.0


# -- bench
def test_wilson_interval():
    lo, hi = wilson(27, 30)
    assert (round(lo, 1), round(hi, 1)) == (74.4, 96.5)
    assert wilson(30, 30)[1] == pytest.approx(100.0) and wilson(0, 30)[0] == pytest.approx(0.0)


def test_parse_levels():
    assert parse_levels("0:0:0, 1:0.002:0.05") == [NoiseLevel(0, 0, 0), NoiseLevel(1, 0.002, 0.05)]
    with pytest.raises(ValueError, match="'1:2'"):
        parse_levels("1:2")
    with pytest.raises(ValueError, match="dropout"):
        parse_levels("1:0.002:1.5")


def _fake(sc, p, success, kind="bench", noise=None, **kw):
    r = {"task": {"kind": kind, "mode": "lockstep", "scenario": sc, "perception": p, "noise": noise}, "success": success,
         "spill_fraction": 0.0 if success else 0.1, "spilled_ml": 0.0, "poured_ml": 50.0, "final_landing_error_m": 0.004,
         "mean_landing_error_m": 0.005, "time_to_first_valid_command_s": 0.1, "perceived_landing_error_m": {"median": 0.001},
         "missed_commands": 0, "add_source_m": 0.002, "add_target_m": 0.001, "hold_reasons": {}, "wall_s": 1.0}
    r.update(kw)
    return r


def test_tables_and_plot(tmp_path):
    lv = NoiseLevel(1, 0.002, 0.05)
    res = [_fake("static", "oracle", i < 9) for i in range(10)] + [_fake("static", "open-loop", i < 2) for i in range(10)]
    res += [_fake("static", "oracle", True, kind="sweep", noise=lv.__dict__) for _ in range(4)]
    meta = {"command": "pourit-sim bench", "seed": 1, "episodes": 10, "rate_hz": 10.0, "max_spill_pct": 1.0, "wall_s": 60.0, "workers": 2}
    summary, md = tables(res, ["static"], ["oracle", "open-loop"], [lv], meta)
    assert summary["bench"]["static"]["oracle"]["success_pct"] == 90.0
    assert summary["bench"]["static"]["open-loop"]["success_pct"] == 20.0
    assert "| static | 93.3 | >= 97 | 90.0 [60-98] (n=10) | 20.0 [6-51] (n=10) |" in md
    assert summary["sweep"][0]["scenarios"]["static"]["success_pct"] == 100.0
    assert summary["sweep"][0]["add_source_median_mm"] == pytest.approx(2.0)
    json.dumps(summary)
    plot_sweep(summary["sweep"], tmp_path / "sweep.png")
    from PIL import Image

    assert Image.open(tmp_path / "sweep.png").size == (1000, 420)


def test_summary_skips_failed_episodes():
    s = summarize([_fake("static", "model", True), {"error": "boom", "success": False}])
    assert s["episodes"] == 1 and s["errors"] == 1 and s["success_pct"] == 100.0


def test_untracked_variants_run_the_same_perception_with_tracking_off():
    from pourit_sim.bench import Task, perception_of
    from pourit_sim.config import SimConfig

    assert perception_of("model") == ("model", {})
    mode, changes = perception_of("model-untracked")
    assert mode == "model" and SimConfig().replace(**changes).daemon.tracking is False
    assert perception_of("oracle-untracked")[0] == "oracle"
    # same seeds and indices, distinct keys (both are kept in one results file)
    a, b = Task("bench", "static", "model", 3, 1), Task("bench", "static", "model-untracked", 3, 1)
    assert a.key != b.key and a.cost == b.cost
