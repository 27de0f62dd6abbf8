"""pourit-sim: the closed-loop pouring simulator's command line (docs/sim.md).

    pourit-sim config                                   # the default configuration (TOML, documented)
    pourit-sim episode --scenario static --perception model [--record ep.mcap] [--mode realtime]
    pourit-sim bench --episodes 30 --scenarios static,linear,random --perception model,oracle,open-loop
    pourit-sim onset --seeds 1 --episodes 20 --scenarios static,linear,random --dry-episodes 6 --out out/sim-onset
    pourit-sim robustness --out out/sim-robustness      # daemon killed mid-pour; pose stream gap
    pourit-sim timing                                   # how long a frame takes here

Exit codes: 0 done, 1 a robustness check failed, 2 a bad argument or configuration (named).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

from .config import ConfigError, default_toml, load_config

REPO = Path(__file__).resolve().parents[3]


def _list(text: str, allowed: tuple, what: str) -> list:
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise ConfigError(f"--{what}: {bad or text!r} not in {list(allowed)}")
    return items


def cmd_config(a) -> int:
    text = default_toml()
    if a.out:
        Path(a.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


def cmd_episode(a) -> int:
    from . import world
    from .episode import PERCEPTIONS, Events
    from .runner import Rig

    cfg = load_config(a.config)
    _list(a.scenario, world.SCENARIOS, "scenario")
    _list(a.perception, PERCEPTIONS, "perception")
    ep = world.make_episode(a.seed, a.scenario, a.index, cfg)
    events = Events(kill_daemon_at_s=a.kill_daemon_at, restart_after_s=a.restart_after, pose_gap_at_s=a.pose_gap_at,
                    pose_gap_s=a.pose_gap)
    work = Path(a.work or (REPO / "out/sim-work"))
    rig = Rig(cfg, work)
    try:
        res = rig.run(ep, a.perception, mode=a.mode, record=Path(a.record) if a.record else None, events=events)
    finally:
        rig.close()
    text = json.dumps(res, indent=1, sort_keys=True)
    if a.json:
        Path(a.json).write_text(text + "\n")
    short = {k: res.get(k) for k in ("success", "poured_ml", "spilled_ml", "spill_fraction", "final_landing_error_m",
                                     "time_to_first_valid_command_s", "commands", "hold_reasons", "missed_commands", "wall_s")}
    print(json.dumps(short, sort_keys=True))
    return 0


def cmd_bench(a) -> int:
    from . import world
    from .bench import DEFAULT_LEVELS, VARIANTS, Task, parse_levels, plot_sweep, run_tasks, tables
    from .episode import PERCEPTIONS

    PERCEPTIONS = tuple(PERCEPTIONS) + tuple(VARIANTS)

    cfg = load_config(a.config)
    scen = _list(a.scenarios, world.SCENARIOS, "scenarios")
    perc = _list(a.perception, PERCEPTIONS, "perception")
    if a.episodes < 0 or (a.episodes == 0 and a.realtime_episodes <= 0 and a.noise_episodes <= 0):
        raise ConfigError(f"--episodes: must be >= 1 (or 0 with --realtime-episodes or --noise-episodes), got {a.episodes}")
    if a.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {a.workers}")
    levels = parse_levels(a.noise_levels) if a.noise_episodes > 0 else []
    if a.bench_oracle_picture:
        cfg = cfg.replace(camera={"oracle_picture": a.bench_oracle_picture})
    counts = {}
    for item in (a.episodes_of or "").split(","):
        if not item.strip():
            continue
        name, _, n = item.partition("=")
        if name.strip() not in perc or not n.strip().isdigit():
            raise ConfigError(f"--episodes-of: {item!r} must be PERCEPTION=N with a perception of --perception {perc}")
        counts[name.strip()] = int(n)
    tasks = [Task("bench", sc, p, i, a.seed) for sc in scen for p in perc for i in range(counts.get(p, a.episodes))]
    if a.realtime_episodes > 0:
        rp = _list(a.realtime_perception, PERCEPTIONS, "realtime-perception")
        tasks += [Task("bench", sc, p, i, a.seed, mode="realtime") for sc in scen for p in rp for i in range(a.realtime_episodes)]
    if levels:
        np_ = _list(a.noise_perception, PERCEPTIONS, "noise-perception")
        # the noise-free level is the bench's own episodes when they are the same runs
        tasks += [Task("sweep", sc, p, i, a.seed, noise=lv) for lv in levels for sc in scen for p in np_
                  for i in range(a.noise_episodes)]
    out = Path(a.out)
    t0 = time.monotonic()
    results = run_tasks(tasks, cfg, out, a.workers, Path(a.record_dir) if a.record_dir else None, progress=not a.no_progress)
    wall = time.monotonic() - t0
    prev = out / "bench.json"
    wall_total = wall
    if prev.exists() and a.resume_wall:
        try:
            wall_total += json.loads(prev.read_text())["meta"].get("wall_s", 0.0)
        except (json.JSONDecodeError, KeyError):
            pass
    meta = {"command": "pourit-sim " + " ".join(shlex.quote(x) for x in sys.argv[1:]), "seed": a.seed, "episodes": a.episodes,
            "rate_hz": cfg.camera.rate_hz, "realtime_rate_hz": cfg.camera.realtime_rate_hz,
            "max_spill_pct": 100 * cfg.success.max_spill_fraction, "workers": a.workers, "wall_s": wall_total,
            "wall_s_this_run": wall, "cpu_count": os.cpu_count(), "config": cfg.as_dict()}
    summary, md = tables(results, scen, perc, levels, meta)
    (out / "bench.json").write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    (out / "bench.md").write_text(md)
    if levels:
        plot_sweep(summary["sweep"], Path(a.plot) if a.plot else out / "noise_sweep.png")
    print(md)
    errors = [r for r in results if "error" in r]
    if errors:
        print(f"{len(errors)} episode(s) failed, e.g. {errors[0]['key']}: {errors[0]['error']}", file=sys.stderr)
    return 0


def _seeds(text: str) -> list[int]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items or not all(x.lstrip("-").isdigit() for x in items):
        raise ConfigError(f"--seeds: {text!r} must be a comma-separated list of integers")
    return [int(x) for x in items]


def cmd_onset(a) -> int:
    """The onset benchmark: --episodes onset episodes per scenario and seed (run to t0 + onset.window_s
    + onset.tail_s) and --dry-episodes dry pours per seed (full length, the scenarios in turn), closed
    loop through the daemon; writes <out>/onset.json and <out>/onset.md."""
    from . import world
    from .bench import VARIANTS, Task, cpu_model, onset_tables, run_tasks
    from .episode import PERCEPTIONS

    cfg = load_config(a.config)
    seeds = _seeds(a.seeds)
    scen = _list(a.scenarios, world.SCENARIOS, "scenarios")
    closed_loop = tuple(p for p in PERCEPTIONS if p != "open-loop") + tuple(VARIANTS)
    perception = _list(a.perception, closed_loop, "perception")
    if len(perception) != 1:
        raise ConfigError(f"--perception: one perception mode, got {perception}")
    if a.episodes < 0 or a.dry_episodes < 0 or a.episodes + a.dry_episodes == 0:
        raise ConfigError(f"--episodes / --dry-episodes: must be >= 0 and not both 0, got {a.episodes} / {a.dry_episodes}")
    if a.workers < 1:
        raise ConfigError(f"--workers: must be >= 1, got {a.workers}")
    p = perception[0]
    tasks = [Task("onset", sc, p, i, seed) for seed in seeds for sc in scen for i in range(a.episodes)]
    tasks += [Task("dry", scen[j % len(scen)], p, j // len(scen), seed) for seed in seeds for j in range(a.dry_episodes)]
    out = Path(a.out)
    t0 = time.monotonic()
    results = run_tasks(tasks, cfg, out, a.workers, Path(a.record_dir) if a.record_dir else None, progress=not a.no_progress)
    wall = time.monotonic() - t0
    meta = {"command": "pourit-sim " + " ".join(shlex.quote(x) for x in sys.argv[1:]), "seeds": seeds,
            "scenarios": scen, "perception": p, "episodes": a.episodes, "dry_episodes": a.dry_episodes,
            "rate_hz": cfg.camera.rate_hz, "workers": a.workers, "wall_s": wall, "cpu_model": cpu_model(),
            "cpu_count": os.cpu_count(), "config": cfg.as_dict()}
    summary, md = onset_tables(results, cfg.onset, meta)
    episodes = [{"key": r["key"], "task": r["task"], "episode": r.get("episode"), "onset": r.get("onset"),
                 "error": r.get("error"), "frames": r.get("frames"), "until_s": r.get("until_s"),
                 "latency_median_s": r.get("latency_median_s"), "wall_s": r.get("wall_s"), "task_wall_s": r.get("task_wall_s")}
                for r in results]
    (out / "onset.json").write_text(json.dumps({**summary, "episodes": episodes}, indent=1, sort_keys=True) + "\n")
    (out / "onset.md").write_text(md)
    print(md)
    errors = [r for r in results if "error" in r]
    if errors:
        print(f"{len(errors)} episode(s) failed, e.g. {errors[0]['key']}: {errors[0]['error']}", file=sys.stderr)
    return 0


def cmd_timing(a) -> int:
    """Wall time of one frame at the daemon camera's resolution: the renderer's render_frame, the
    per-episode FrameRenderer, the mask alone, PNG encoding, and the physics of one period."""
    import numpy as np
    from pourit_train.render import render_frame

    from . import messages as M
    from . import world
    from .render import FrameRenderer, render_mask

    cfg = load_config(a.config)
    ep = world.make_episode(a.seed, "linear", 0, cfg)
    fr = FrameRenderer(ep.base, ep.style)
    times = {"render_frame_s": [], "frame_renderer_s": [], "mask_only_s": [], "png_encode_s": [], "physics_per_period_s": []}
    s = world.initial_state(ep)
    period = 1.0 / cfg.camera.rate_hz
    ts = np.linspace(1.0, ep.duration - 1.0, a.frames)
    for t in ts:
        t0 = time.perf_counter()
        s2 = world.advance(ep, s, s.t + period)
        times["physics_per_period_s"].append(time.perf_counter() - t0)
        s = world.advance(ep, s2, t)
        p = world.scene_params(ep, world.observe(ep, s))
        t0 = time.perf_counter()
        render_frame(p, ep.style, np.random.default_rng(0))
        t1 = time.perf_counter()
        rgb, _, _ = fr.render(p, np.random.default_rng(0))
        t2 = time.perf_counter()
        render_mask(p)
        t3 = time.perf_counter()
        M.encode_png(rgb, cfg.camera.png_compress_level)
        t4 = time.perf_counter()
        times["render_frame_s"].append(t1 - t0)
        times["frame_renderer_s"].append(t2 - t1)
        times["mask_only_s"].append(t3 - t2)
        times["png_encode_s"].append(t4 - t3)
    out = {k: {"median": float(np.median(v)), "max": float(np.max(v))} for k, v in times.items()}
    out["frames"] = a.frames
    out["resolution"] = [ep.base.width, ep.base.height]
    print(json.dumps(out, indent=1, sort_keys=True))
    return 0


def cmd_robustness(a) -> int:
    from .robustness import run_robustness

    cfg = load_config(a.config)
    report = run_robustness(cfg, Path(a.out), seed=a.seed, scenario=a.scenario, perception=a.perception, index=a.index)
    print(json.dumps(report["checks"], indent=1, sort_keys=True))
    return 0 if report["ok"] else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="pourit-sim", description="closed-loop pouring simulator with pourit-daemon in the loop")
    sub = ap.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("config", help="print the default configuration (TOML)")
    c.add_argument("--out", help="write it to this file instead")
    c.set_defaults(fn=cmd_config)

    def common(p):
        p.add_argument("--config", help="simulator configuration TOML (any subset of `pourit-sim config`)")
        p.add_argument("--seed", type=int, default=1)

    e = sub.add_parser("episode", help="one episode")
    common(e)
    e.add_argument("--scenario", default="static", help="static | linear | random")
    e.add_argument("--perception", default="model", help="model | oracle | open-loop")
    e.add_argument("--index", type=int, default=0, help="episode index within the scenario")
    e.add_argument("--mode", default="lockstep", choices=["lockstep", "realtime"])
    e.add_argument("--record", help="write the episode as an MCAP session (format v1)")
    e.add_argument("--json", help="write the full result as JSON")
    e.add_argument("--work", help="folder for the daemon's robot.toml and log (default out/sim-work)")
    e.add_argument("--kill-daemon-at", type=float, default=None, help="SIGKILL the daemon at this simulated time (s)")
    e.add_argument("--restart-after", type=float, default=0.3, help="... and restart it this much later (simulated s)")
    e.add_argument("--pose-gap-at", type=float, default=None, help="publish no pose from this simulated time (s)")
    e.add_argument("--pose-gap", type=float, default=0.3, help="... for this long (s)")
    e.set_defaults(fn=cmd_episode)

    b = sub.add_parser("bench", help="success rates (and the pose-noise sweep)")
    common(b)
    b.add_argument("--episodes", type=int, default=30, help="episodes per scenario and perception mode")
    b.add_argument("--scenarios", default="static,linear,random")
    b.add_argument("--perception", default="model,oracle,open-loop",
                   help="perception modes: model, oracle, open-loop, and the variants model-untracked, oracle-untracked "
                        "(the same with the daemon's [tracking] off, on the same seeds)")
    b.add_argument("--episodes-of", help="PERCEPTION=N,...: another episode count per scenario for these perceptions")
    b.add_argument("--workers", type=int, default=2, help="parallel rigs (one simulator + daemon each)")
    b.add_argument("--out", default=str(REPO / "out/sim-bench"), help="results folder (resumable)")
    b.add_argument("--noise-levels", default=DEFAULT_LEVELS_TEXT, help="rot_deg:trans_m:dropout,... for the sweep")
    b.add_argument("--noise-episodes", type=int, default=0, help="episodes per scenario and noise level (0: no sweep)")
    b.add_argument("--noise-perception", default="oracle", help="perception mode(s) of the sweep")
    b.add_argument("--realtime-episodes", type=int, default=0, help="episodes per scenario in real-time mode")
    b.add_argument("--realtime-perception", default="model")
    b.add_argument("--bench-oracle-picture", choices=["render", "mask"], default="mask",
                   help="camera.oracle_picture for the bench (the daemon ignores the picture with --oracle-mask)")
    b.add_argument("--record-dir", help="record every episode as MCAP here")
    b.add_argument("--plot", help="noise-sweep plot (PNG; default <out>/noise_sweep.png)")
    b.add_argument("--resume-wall", action="store_true", help="add the previous run's wall time (a resumed run)")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(fn=cmd_bench)

    o = sub.add_parser("onset", help="onset latency by flow rate and stream width; false onsets (docs/sim.md)")
    o.add_argument("--config", help="simulator configuration TOML (any subset of `pourit-sim config`)")
    o.add_argument("--seeds", default="1", help="episode seeds, comma-separated")
    o.add_argument("--episodes", type=int, default=20, help="onset episodes per scenario and seed")
    o.add_argument("--scenarios", default="static,linear,random")
    o.add_argument("--dry-episodes", type=int, default=6, help="dry pours (an empty source container) per seed, "
                   "full length, the scenarios in turn")
    o.add_argument("--perception", default="model", help="model | oracle | model-untracked | oracle-untracked")
    o.add_argument("--workers", type=int, default=2, help="parallel rigs (one simulator + daemon each)")
    o.add_argument("--out", default=str(REPO / "out/sim-onset"), help="results folder (resumable)")
    o.add_argument("--record-dir", help="record every episode as MCAP here")
    o.add_argument("--no-progress", action="store_true")
    o.set_defaults(fn=cmd_onset)

    t = sub.add_parser("timing", help="wall time of one rendered frame (the budget of docs/sim.md)")
    common(t)
    t.add_argument("--frames", type=int, default=10)
    t.set_defaults(fn=cmd_timing)

    r = sub.add_parser("robustness", help="daemon killed and restarted mid-pour; 300 ms pose gap")
    common(r)
    r.add_argument("--out", default=str(REPO / "out/sim-robustness"))
    r.add_argument("--scenario", default="linear")
    r.add_argument("--perception", default="oracle")
    r.add_argument("--index", type=int, default=0)
    r.set_defaults(fn=cmd_robustness)

    a = ap.parse_args(argv)
    try:
        return a.fn(a)
    except ConfigError as e:
        print(f"pourit-sim: {e}", file=sys.stderr)
        return 2
    except FileNotFoundError as e:
        print(f"pourit-sim: {e}", file=sys.stderr)
        return 2


from .bench import DEFAULT_LEVELS as DEFAULT_LEVELS_TEXT  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
