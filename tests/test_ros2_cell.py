"""A ROS 2 robot cell as it is (tests/ros2_cell.py): the sample session recorded as a real cell
records it, a rosbag2 written with rosbags (Jazzy types), with the hand-eye and both containers
only in a tf tree (static chains, the arm's driver at 100 Hz out of phase and late, a fiducial),
and the camera as its driver publishes it (a rectified image with the raw lens in CameraInfo, or
a raw image through a wide-angle lens). Judged against the same frames in pourit's own format:
the pouring frames valid and the landing points where the own format puts them."""
from __future__ import annotations

import json
import math

import pytest

from rust_tools import REPO, binary
from test_sessions import SAMPLE, landing_errors, run

pytest.importorskip("rosbags")
pytest.importorskip("cv2")

import ros2_cell  # noqa: E402


@pytest.fixture(scope="module")
def cli():
    return binary("POURIT_CLI_RELEASE", "release pourit-cli binary")


def jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def own(cli, model, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("own_cell")
    r = run(cli, "replay", SAMPLE / "session.mcap", "--config", SAMPLE / "robot.toml", "--model", model, "--jsonl", tmp / "own.jsonl", "--no-images", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    return {line["stamp_ns"]: line for line in jsonl(tmp / "own.jsonl")}


def cell_config(tmp_path, kind: str):
    text = (SAMPLE / "robot.toml").read_text().replace('path = "../../models/', f'path = "{(REPO / "models").as_posix()}/')
    cfg = tmp_path / f"cell_{kind}.toml"
    cfg.write_text(text + ros2_cell.ros2_section(kind))
    return cfg


def compare(own: dict, cell_lines: list[dict]) -> dict:
    """Per frame (by the sample's stamp): pouring frames valid, landing point distances."""
    gt = {g["stamp_ns"]: g for g in jsonl(SAMPLE / "ground_truth.jsonl")}
    by = {line["stamp_ns"] - ros2_cell.T0: line for line in cell_lines}
    assert sorted(by) == sorted(own), "the cell gives one line per image, at the image stamps"
    pouring = [s for s in own if gt[s]["pouring"]]
    valid = [s for s in pouring if by[s]["feedback"]["valid"]]
    own_valid = [s for s in pouring if own[s]["feedback"]["valid"]]
    d = sorted(math.dist(by[s]["feedback"]["landing_point_base"], own[s]["feedback"]["landing_point_base"])
               for s in valid if own[s]["feedback"]["landing_point_base"] and by[s]["feedback"]["landing_point_base"])
    p90 = d[min(len(d) - 1, int(math.ceil(0.9 * len(d))) - 1)] if d else math.inf
    return {"pouring": len(pouring), "valid": len(valid), "own_valid": len(own_valid), "n": len(d), "median_m": d[len(d) // 2] if d else math.inf, "p90_m": p90, "max_m": d[-1] if d else math.inf}


def replay_cell(cli, model, tmp_path, bag, kind, name):
    cfg = cell_config(tmp_path, kind)
    info = run(cli, "info", bag, "--config", cfg, "--json")
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    assert report["missing"] == [] and report["input_issues"] == {}, report
    assert report["valid_inputs"]["images"] == 90 and report["valid_inputs"]["source_poses"] == 90 and report["valid_inputs"]["target_poses"] == 90, report
    assert report["tf_chains"]["source container"]["tree"].startswith("connected through"), report["tf_chains"]
    r = run(cli, "replay", bag, "--config", cfg, "--model", model, "--jsonl", tmp_path / f"{name}.jsonl", "--no-images", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr, r.stderr
    return jsonl(tmp_path / f"{name}.jsonl")


def ground_truth_errors(lines):
    """Landing errors against the renderer's truth (observed frames), sorted, in metres."""
    shifted = [dict(line, stamp_ns=line["stamp_ns"] - ros2_cell.T0) for line in lines]
    return landing_errors(shifted, jsonl(SAMPLE / "ground_truth.jsonl"))


def p90(e):
    return e[min(len(e) - 1, int(math.ceil(0.9 * len(e))) - 1)]


def test_a_robot_cells_bag_gives_the_own_formats_feedback(cli, model, own, tmp_path):
    """The cell of the issue: image_rect with the raw lens in CameraInfo, every pose in the tree."""
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag_rectified", "rectified")
    c = compare(own, replay_cell(cli, model, tmp_path, bag, "rectified", "cell"))
    print(f"rectified: {c['valid']}/{c['pouring']} pouring frames valid (own format {c['own_valid']}), landing point vs own: "
          f"median {c['median_m'] * 1e3:.2f} mm, p90 {c['p90_m'] * 1e3:.2f} mm, max {c['max_m'] * 1e3:.2f} mm (n={c['n']})")
    assert c["valid"] >= 58, c
    assert c["p90_m"] <= 0.0015, c


def test_a_raw_camera_with_a_wide_angle_lens_lands_where_the_truth_is(cli, model, own, tmp_path):
    """Raw frames through a wide-angle lens (plumb_bob, k1 = -0.28), CameraInfo with its K and D.
    The model sees other pixels than in the own format (the lens resamples and shrinks the scene),
    so frame-by-frame agreement with the own format is perception noise; the measure is the
    renderer's ground truth: with the lens applied the landing points are as accurate as the own
    format's, and more accurate than the same frames lifted through a pinhole (the lens left out
    of CameraInfo). The geometry alone (the same mask through the lens, exactly) is
    crates/pourit-core/tests/analytic_pipeline.rs: within 0.1 mm of the ideal camera's."""
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag_raw", "raw")
    lines = replay_cell(cli, model, tmp_path, bag, "raw", "raw")
    c = compare(own, lines)
    pinhole = replay_cell(cli, model, tmp_path, ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag_pinhole", "raw", lens_in_info=False), "raw", "pinhole")
    e_lens, e_pinhole = ground_truth_errors(lines), ground_truth_errors(pinhole)
    e_own = landing_errors(list(own.values()), jsonl(SAMPLE / "ground_truth.jsonl"))
    for name, e in (("own format (rectified)", e_own), ("raw + lens", e_lens), ("raw, lens left out", e_pinhole)):
        print(f"{name}: landing error vs ground truth median {e[len(e) // 2] * 1e3:.2f} mm, p90 {p90(e) * 1e3:.2f} mm (n={len(e)})")
    print(f"raw + lens vs own format: median {c['median_m'] * 1e3:.2f} mm, p90 {c['p90_m'] * 1e3:.2f} mm; {c['valid']}/{c['pouring']} pouring frames valid")
    assert c["valid"] >= 58, c
    assert len(e_lens) >= 55, len(e_lens)
    assert p90(e_lens) <= p90(e_own) + 0.001, (p90(e_lens), p90(e_own))
    assert e_lens[len(e_lens) // 2] <= e_pinhole[len(e_pinhole) // 2], (e_lens[len(e_lens) // 2], e_pinhole[len(e_pinhole) // 2])


def test_info_names_the_missing_link_of_a_chain(cli, tmp_path):
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag", "rectified", omit_child=ros2_cell.SOURCE)
    info = run(cli, "info", bag, "--config", cell_config(tmp_path, "rectified"), "--json")
    assert info.returncode == 0, info.stderr
    report = json.loads(info.stdout)
    (missing,) = [m for m in report["missing"] if "source container" in m]
    assert 'frame "held_cup" never appeared on /tf or /tf_static' in missing, missing
    # the grasp there, the arm's driver silent: the chain is not connected, named by its roots
    bag = ros2_cell.write_cell_bag(SAMPLE / "session.mcap", tmp_path / "bag2", "rectified", omit_child="wrist")
    report = json.loads(run(cli, "info", bag, "--config", cell_config(tmp_path, "rectified"), "--json").stdout)
    (missing,) = [m for m in report["missing"] if "source container" in m]
    assert 'rooted at "wrist"' in missing and 'rooted at "base_link"' in missing, missing
    assert report["input_issues"].get("tf_not_connected") == 90, report["input_issues"]
