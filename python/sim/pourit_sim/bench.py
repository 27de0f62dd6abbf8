"""The benchmark: success rates per scenario and perception mode, and the pose-noise sweep.

Episodes run in ``workers`` processes, each with its own rig (Zenoh session on its own loopback
port, its own robot id, a fresh daemon per episode). Every finished episode is appended to
``<out>/episodes.jsonl`` at once, keyed by (kind, scenario, perception, noise level, index) and the
configuration's hash, so an interrupted run resumes where it stopped. The tables are computed
from that file: ``<out>/bench.json`` and ``<out>/bench.md``, plus ``<out>/noise_sweep.png``.

The onset benchmark (``pourit-sim onset``, docs/sim.md 'Onset benchmark') runs its tasks the same
way: ``onset`` episodes (the trickle drawn from ``onset.aim_fraction``, run to t0 + window) and
``dry`` pours (the same motion with an empty container, run to the end); ``onset_tables`` writes
``<out>/onset.json`` and ``<out>/onset.md``, stratified by the flow rate and by the stream's width
in pixels at t0 + 0.2 s.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import onset, world
from .config import OnsetConfig, SimConfig, config_from_dict

PAPER = {"static": 93.3, "linear": 73.3, "random": 60.0}  # PourIt! Table 4, 15 real-robot attempts each
GOAL = {"static": 97.0, "linear": 97.0, "random": 93.0}
#: The onset goal (the issue's): over the pours of at least min_flow_ml_s at t0 + 0.2 s, latency
#: median and p90 at most these, and no miss.
ONSET_GOAL = {"min_flow_ml_s": 1.0, "latency_median_ms": 100.0, "latency_p90_ms": 250.0}


@dataclass(frozen=True)
class NoiseLevel:
    rotation_deg: float
    translation_m: float
    dropout: float

    @property
    def label(self) -> str:
        return f"{self.rotation_deg:g} deg / {self.translation_m * 1000:g} mm / {self.dropout * 100:g} %"

    @property
    def key(self) -> str:
        return f"{self.rotation_deg:g}:{self.translation_m:g}:{self.dropout:g}"


def parse_levels(text: str) -> list[NoiseLevel]:
    """'rot_deg:trans_m:dropout,...' -> levels; names the bad item."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        parts = item.split(":")
        if len(parts) != 3:
            raise ValueError(f"noise level {item!r}: expected rotation_deg:translation_m:dropout")
        try:
            r, t, d = (float(p) for p in parts)
        except ValueError:
            raise ValueError(f"noise level {item!r}: not numbers") from None
        if r < 0 or t < 0 or not 0 <= d < 1:
            raise ValueError(f"noise level {item!r}: need rotation >= 0, translation >= 0, 0 <= dropout < 1")
        out.append(NoiseLevel(r, t, d))
    if not out:
        raise ValueError(f"noise levels {text!r}: none given")
    return out


DEFAULT_LEVELS = "0:0:0,0.5:0.001:0.02,1:0.002:0.05,2:0.004:0.1,4:0.008:0.2"


def config_hash(cfg: SimConfig) -> str:
    return hashlib.sha256(json.dumps(cfg.as_dict(), sort_keys=True).encode()).hexdigest()[:12]


#: Perception modes of the bench beyond the episode's own (model, oracle, open-loop): the same
#: perception with a daemon setting changed, so that a run compares both on the same seeds.
VARIANTS = {"model-untracked": ("model", {"daemon": {"tracking": False}}),
            "oracle-untracked": ("oracle", {"daemon": {"tracking": False}})}


def perception_of(name: str) -> tuple[str, dict]:
    """(the episode's perception mode, config sections to replace) of a bench perception name."""
    return VARIANTS.get(name, (name, {}))


@dataclass(frozen=True)
class Task:
    kind: str  # "bench" | "sweep" | "onset" (run to t0 + onset.window_s) | "dry" (an empty container)
    scenario: str
    perception: str
    index: int
    seed: int
    mode: str = "lockstep"
    noise: NoiseLevel | None = None

    @property
    def key(self) -> str:
        n = self.noise.key if self.noise else "-"
        return f"{self.kind}|{self.mode}|{self.scenario}|{self.perception}|{n}|{self.seed}|{self.index}"

    @property
    def cost(self) -> float:
        """Relative wall time (for ordering: expensive first)."""
        per_episode = {"model": 10.0, "oracle": 2.0, "open-loop": 0.3}[perception_of(self.perception)[0]]
        return per_episode * (3.0 if self.mode == "realtime" else 1.0) * (ONSET_RUN_SHARE if self.kind == "onset" else 1.0)


ONSET_RUN_SHARE = 0.3  # an onset episode runs to t0 + 1.6 s, about 2.1 s of the pour's 7.3 s (ordering only)


# -- worker side
_RIG = None


def _worker_init(cfg_dict: dict, workdir: str, counter):
    global _RIG
    from .runner import Rig

    with counter.get_lock():
        wid = counter.value
        counter.value += 1
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _RIG = (Rig(config_from_dict(cfg_dict), Path(workdir) / f"w{wid}", robot_id=f"sim{wid}"), config_from_dict(cfg_dict), workdir)


def _run_task(args) -> dict:
    task, record_dir = args
    rig, cfg, _ = _RIG
    if task.noise is not None:
        cfg = cfg.replace(noise={"rotation_deg": task.noise.rotation_deg, "translation_m": task.noise.translation_m,
                                 "dropout": task.noise.dropout})
    perception, changes = perception_of(task.perception)
    if changes:
        cfg = cfg.replace(**changes)
    t0 = time.monotonic()
    try:
        ep = world.make_episode(task.seed, task.scenario, task.index, cfg, onset=task.kind == "onset", dry=task.kind == "dry")
        until = onset.run_until(ep, cfg) if task.kind == "onset" else None
        rec = None
        if record_dir:
            prefix = f"{task.kind}-{task.seed}-" if task.kind in ("onset", "dry") else ""
            rec = Path(record_dir) / f"{prefix}{task.scenario}-{task.perception}-{task.mode}-{task.index:03d}.mcap"
        res = rig.run(ep, perception, mode=task.mode, record=rec, cfg=cfg, until_s=until)
    except Exception as e:  # one broken episode is reported, not fatal
        res = {"error": f"{type(e).__name__}: {e}", "success": False}
    res["key"] = task.key
    res["task"] = {"kind": task.kind, "scenario": task.scenario, "perception": task.perception, "index": task.index,
                   "seed": task.seed, "mode": task.mode, "noise": task.noise.__dict__ if task.noise else None}
    res["task_wall_s"] = time.monotonic() - t0
    return res


def run_tasks(tasks: list[Task], cfg: SimConfig, out: Path, workers: int, record_dir: Path | None = None,
              progress: bool = True) -> list[dict]:
    """Run the tasks not yet in ``out/episodes.jsonl`` (same configuration); return every result."""
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    path = out / "episodes.jsonl"
    h = config_hash(cfg)
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by an interruption
            if r.get("config_hash") == h and "error" not in r:
                done[r["key"]] = r
    todo = [t for t in tasks if t.key not in done]
    todo.sort(key=lambda t: -t.cost)
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="episodes", disable=not progress, smoothing=0.05)
    results = dict(done)
    # lockstep episodes on every worker; real-time ones afterwards on one (nothing else running:
    # on the wall clock the frame rate depends on the free cores)
    batches = [([t for t in todo if t.mode == "lockstep"], workers), ([t for t in todo if t.mode == "realtime"], 1)]
    ctx = mp.get_context("spawn")
    counter = ctx.Value("i", 0)
    for batch, nw in batches:
        if not batch:
            continue
        with open(path, "a") as f, ctx.Pool(nw, initializer=_worker_init, initargs=(cfg.as_dict(), str(out / "work"), counter)) as pool:
            for res in pool.imap_unordered(_run_task, [(t, str(record_dir) if record_dir else None) for t in batch]):
                res["config_hash"] = h
                f.write(json.dumps(res, sort_keys=True) + "\n")
                f.flush()
                results[res["key"]] = res
                bar.update(1)
                if "error" in res:
                    bar.write(f"episode {res['key']} failed: {res['error']}")
                else:
                    bar.set_postfix_str(progress_note(res))
    bar.close()
    return [results[t.key] for t in tasks if t.key in results]


def progress_note(res: dict) -> str:
    """The progress bar's note on a finished episode."""
    t, o = res["task"], res.get("onset") or {}
    head = f"{t['scenario']}/{t['perception']}"
    if t["kind"] == "onset":
        seen = "miss" if o.get("latency_s") is None else f"{_fmt(1000 * o['latency_s'], 0)} ms"
        return f"{head} onset {seen} at {_fmt(o.get('flow_ml_s_at_t0_plus_0_2'), 1)} ml/s"
    if t["kind"] == "dry":
        return f"{head} dry: {o.get('false_onset_frames')} false onset frames"
    return f"{head}: {'ok' if res['success'] else 'spill'} {res['spill_fraction'] * 100:.2f}%"


# -- statistics
def wilson(k: int, n: int, z: float = 1.96) -> tuple:
    """95 % Wilson score interval of a proportion k/n (percent)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    hw = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (100 * max(0.0, c - hw), 100 * min(1.0, c + hw))


def _q(xs, q):
    xs = [x for x in xs if x is not None]
    return float(np.quantile(xs, q)) if xs else None


def summarize(results: list[dict]) -> dict:
    ok = [r for r in results if "error" not in r]
    n, k = len(ok), sum(r["success"] for r in ok)
    lo, hi = wilson(k, n)
    fl = [r["final_landing_error_m"] for r in ok]
    return {
        "episodes": n, "errors": len(results) - n, "successes": k, "success_pct": 100 * k / n if n else None,
        "success_ci95_pct": [lo, hi],
        "spill_fraction_median_pct": 100 * _q([r["spill_fraction"] for r in ok], 0.5) if ok else None,
        "spill_fraction_p90_pct": 100 * _q([r["spill_fraction"] for r in ok], 0.9) if ok else None,
        "spilled_ml_median": _q([r["spilled_ml"] for r in ok], 0.5),
        "poured_ml_median": _q([r["poured_ml"] for r in ok], 0.5),
        "final_landing_error_median_mm": None if _q(fl, 0.5) is None else 1000 * _q(fl, 0.5),
        "final_landing_error_p90_mm": None if _q(fl, 0.9) is None else 1000 * _q(fl, 0.9),
        "mean_landing_error_median_mm": None if _q([r["mean_landing_error_m"] for r in ok], 0.5) is None else
        1000 * _q([r["mean_landing_error_m"] for r in ok], 0.5),
        "time_to_first_valid_command_median_s": _q([r["time_to_first_valid_command_s"] for r in ok], 0.5),
        "time_to_first_valid_command_p90_s": _q([r["time_to_first_valid_command_s"] for r in ok], 0.9),
        "no_valid_command": sum(r["time_to_first_valid_command_s"] is None for r in ok),
        "perceived_landing_error_median_mm": None if not ok or _q([(r["perceived_landing_error_m"] or {}).get("median") for r in ok], 0.5) is None
        else 1000 * _q([(r["perceived_landing_error_m"] or {}).get("median") for r in ok], 0.5),
        "missed_commands": sum(r["missed_commands"] for r in ok),
        "add_source_median_mm": None if _q([r["add_source_m"] for r in ok], 0.5) is None else 1000 * _q([r["add_source_m"] for r in ok], 0.5),
        "add_target_median_mm": None if _q([r["add_target_m"] for r in ok], 0.5) is None else 1000 * _q([r["add_target_m"] for r in ok], 0.5),
        "unhealthy_or_stale_holds": sum(v for r in ok for kk, v in r["hold_reasons"].items()
                                        if kk.endswith(("STALE_POSE", "UNHEALTHY_POSE", "NO_SOURCE_POSE"))),
        "wall_s_median": _q([r["wall_s"] for r in ok], 0.5),
        "onset": onset_stats([r["onset"] for r in ok if (r.get("onset") or {}).get("t0_s") is not None]),
    }


def onset_stats(onsets: list[dict]) -> dict:
    """Latency and volume before detection (median / p90, over the detected pours) and misses of
    episodes' ``onset`` dicts (of pours: t0 not None)."""
    det = [o for o in onsets if not o["missed"]]
    lat = [1000 * o["latency_s"] for o in det]
    vol = [o["poured_before_det_ml"] for o in det]
    return {"episodes": len(onsets), "misses": len(onsets) - len(det),
            "latency_median_ms": _q(lat, 0.5), "latency_p90_ms": _q(lat, 0.9),
            "poured_before_det_median_ml": _q(vol, 0.5), "poured_before_det_p90_ml": _q(vol, 0.9)}


def _onset_cell(o: dict) -> str:
    """'median / p90 ms, misses / n' of ``onset_stats``."""
    if not o["episodes"]:
        return "—"
    return f"{_fmt(o['latency_median_ms'], 0)} / {_fmt(o['latency_p90_ms'], 0)}, {o['misses']}/{o['episodes']}"


def _fmt(x, nd=1, unit=""):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{nd}f}{unit}"


def tables(results: list[dict], scenarios, perceptions, levels, meta: dict) -> tuple[dict, str]:
    by = {}
    for r in results:
        t = r["task"]
        by.setdefault((t["kind"], t["mode"], t["scenario"], t["perception"], json.dumps(t["noise"], sort_keys=True)), []).append(r)
    out = {"meta": meta, "paper_pct": PAPER, "goal_pct": GOAL, "bench": {}, "realtime": {}, "sweep": []}
    md = [f"# pourit-sim benchmark", "", f"`{meta['command']}`", "",
          f"seed {meta['seed']}, {meta['episodes']} episodes per scenario and perception mode, camera "
          f"{meta['rate_hz']:g} Hz lockstep, success = at most {meta['max_spill_pct']:g} % of the poured volume "
          f"outside the mouth; wall time {meta['wall_s'] / 60:.1f} min on {meta['workers']} workers.", "",
          "## Success rate (%), lockstep", "",
          "| scenario | paper (real robot, n=15) | goal | " + " | ".join(perceptions) + " |",
          "|---|---|---|" + "---|" * len(perceptions)]
    for sc in scenarios:
        cells = []
        for p in perceptions:
            rs = by.get(("bench", "lockstep", sc, p, "null"), [])
            s = summarize(rs)
            out["bench"].setdefault(sc, {})[p] = s
            cells.append(f"{_fmt(s['success_pct'])} [{_fmt(s['success_ci95_pct'][0], 0)}-{_fmt(s['success_ci95_pct'][1], 0)}] (n={s['episodes']})" if s["episodes"] else "—")
        md.append(f"| {sc} | {PAPER[sc]} | >= {GOAL[sc]:g} | " + " | ".join(cells) + " |")
    md += ["", "Brackets: 95 % Wilson interval.", "", "## Details, lockstep", "",
           "| scenario | perception | spill median / p90 (%) | spilled median (ml) | poured median (ml) | final landing error median / p90 (mm) | flow-weighted landing error median (mm) | first valid command after onset median / p90 (s) | episodes without one | perceived-landing error median (mm) | missed commands | onset latency median / p90 (ms), misses |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for sc in scenarios:
        for p in perceptions:
            s = out["bench"][sc][p]
            if not s["episodes"]:
                continue
            md.append(f"| {sc} | {p} | {_fmt(s['spill_fraction_median_pct'], 2)} / {_fmt(s['spill_fraction_p90_pct'], 2)} | "
                      f"{_fmt(s['spilled_ml_median'], 2)} | {_fmt(s['poured_ml_median'], 0)} | "
                      f"{_fmt(s['final_landing_error_median_mm'])} / {_fmt(s['final_landing_error_p90_mm'])} | "
                      f"{_fmt(s['mean_landing_error_median_mm'])} | {_fmt(s['time_to_first_valid_command_median_s'], 2)} / "
                      f"{_fmt(s['time_to_first_valid_command_p90_s'], 2)} | {s['no_valid_command'] if p != 'open-loop' else '—'} | "
                      f"{_fmt(s['perceived_landing_error_median_mm'])} | {s['missed_commands'] if p != 'open-loop' else '—'} | "
                      f"{_onset_cell(s['onset']) if p != 'open-loop' else '—'} |")
    rt = [(k, v) for k, v in by.items() if k[0] == "bench" and k[1] == "realtime"]
    if rt:
        md += ["", f"## Real-time mode (camera {meta.get('realtime_rate_hz', 0):g} Hz on the wall clock, latest command wins)", "",
               "| scenario | perception | success (%) | episodes | spill median (%) | final landing error median (mm) | frames captured / skipped |",
               "|---|---|---|---|---|---|---|"]
        for (kind, mode, sc, p, _), rs in sorted(rt):
            s = summarize(rs)
            out["realtime"].setdefault(sc, {})[p] = s
            late = sum(r.get("late_frames", 0) for r in rs if "error" not in r)
            cap = sum(r.get("frames_captured", 0) for r in rs if "error" not in r)
            md.append(f"| {sc} | {p} | {_fmt(s['success_pct'])} [{_fmt(s['success_ci95_pct'][0], 0)}-{_fmt(s['success_ci95_pct'][1], 0)}] | "
                      f"{s['episodes']} | {_fmt(s['spill_fraction_median_pct'], 2)} | {_fmt(s['final_landing_error_median_mm'])} | {cap} / {late} |")
    if levels:
        sw = [(k, v) for k, v in by.items() if k[0] == "sweep"]
        sweep_scen = sorted({k[2] for k, _ in sw}, key=lambda s: list(PAPER).index(s))
        sweep_perc = sorted({k[3] for k, _ in sw})
        md += ["", f"## Pose-noise sweep ({', '.join(sweep_perc)} perception, lockstep)", "",
               "Noise per published pose: rotation std per axis / translation std per axis / dropout probability.", "",
               "| noise | ADD source / target median (mm) | " + " | ".join(f"{sc}: success (%) / final landing error median (mm)" for sc in sweep_scen) +
               " | pose holds (stale/unhealthy/no pose) |", "|---|---|" + "---|" * len(sweep_scen) + "---|"]
        for lv in levels:
            row = {"level": lv.__dict__, "label": lv.label, "scenarios": {}}
            cells, adds, holds = [], [], 0
            for sc in sweep_scen:
                rs = [r for (k, v) in sw if k[2] == sc and k[4] == json.dumps(lv.__dict__, sort_keys=True) for r in v]
                s = summarize(rs)
                row["scenarios"][sc] = s
                cells.append(f"{_fmt(s['success_pct'])} (n={s['episodes']}) / {_fmt(s['final_landing_error_median_mm'])}")
                adds.append((s["add_source_median_mm"], s["add_target_median_mm"]))
                holds += s["unhealthy_or_stale_holds"]
            a_s = _q([a for a, _ in adds], 0.5)
            a_t = _q([b for _, b in adds], 0.5)
            row["add_source_median_mm"], row["add_target_median_mm"], row["pose_holds"] = a_s, a_t, holds
            out["sweep"].append(row)
            md.append(f"| {lv.label} | {_fmt(a_s, 2)} / {_fmt(a_t, 2)} | " + " | ".join(cells) + f" | {holds} |")
    return out, "\n".join(md) + "\n"


# -- the onset benchmark
def cpu_model() -> str:
    """The CPU's name ("model name" of /proc/cpuinfo; the platform's processor elsewhere)."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name":
                return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def bins(edges) -> list[tuple]:
    """(low or None, high or None, label) of the bins between ``edges``: < e0, e0-e1, ..., >= eN."""
    out = [(None, edges[0], f"< {edges[0]:g}")]
    out += [(a, b, f"{a:g}-{b:g}") for a, b in zip(edges, edges[1:])]
    return out + [(edges[-1], None, f">= {edges[-1]:g}")]


def _in(x: float, low, high) -> bool:
    return (low is None or x >= low) and (high is None or x < high)


def onset_tables(results: list[dict], ocfg: OnsetConfig, meta: dict) -> tuple[dict, str]:
    """The onset benchmark's summary and markdown from the ``onset`` and ``dry`` tasks' results:
    latency, volume before detection and misses by flow rate and by stream width at t0 + 0.2 s, the
    goal row, and false onsets per minute of no-liquid video."""
    ok = [r for r in results if "error" not in r]
    pours = [r["onset"] for r in ok if r["task"]["kind"] == "onset" and r["onset"]["t0_s"] is not None]
    dry = [r["onset"] for r in ok if r["task"]["kind"] == "dry"]
    flow_key, width_key = "flow_ml_s_at_t0_plus_0_2", "stream_width_px_at_t0_plus_0_2"
    probe = f"t0 + {onset.PROBE_DELAY_S:g} s"
    g = ONSET_GOAL
    goal_rows = [o for o in pours if o[flow_key] >= g["min_flow_ml_s"]]
    goal = onset_stats(goal_rows)
    goal_met = bool(goal["episodes"] and goal["misses"] == 0 and goal["latency_median_ms"] <= g["latency_median_ms"]
                    and goal["latency_p90_ms"] <= g["latency_p90_ms"])
    summary = {"meta": meta, "goal": {**g, "met": goal_met, **goal}, "by_flow_ml_s": [], "by_width_px": [],
               "all": onset_stats(pours), "false_onsets": {}}
    head = "| latency median / p90 (ms) | volume before detection median / p90 (ml) | misses |"

    def row(label: str, rows: list[dict]) -> tuple[dict, str]:
        st = onset_stats(rows)
        return {"bin": label, **st}, (f"| {label} | {_fmt(st['latency_median_ms'], 0)} / {_fmt(st['latency_p90_ms'], 0)} | "
                                      f"{_fmt(st['poured_before_det_median_ml'], 2)} / {_fmt(st['poured_before_det_p90_ml'], 2)} | "
                                      f"{st['misses']} / {st['episodes']} |")

    md = ["# pourit-sim onset benchmark", "", f"`{meta['command']}`", "",
          f"seeds {', '.join(str(x) for x in meta['seeds'])}; CPU {meta['cpu_model']} ({meta['cpu_count']} cores); "
          f"{meta['episodes']} onset episodes per scenario and seed ({', '.join(meta['scenarios'])}), "
          f"{meta['dry_episodes']} dry pours per seed; perception {meta['perception']}, camera {meta['rate_hz']:g} Hz "
          f"lockstep, closed loop with the daemon's defaults; wall time {meta['wall_s'] / 60:.1f} min on "
          f"{meta['workers']} workers.", "",
          f"Latency = t_det - t0: t0 the first frame with liquid leaving the lip, t_det the first frame of a run of "
          f"{onset.DETECTION_RUN_FRAMES} consecutive frames of valid, observed feedback (not PREDICTED) landing within "
          f"{onset.MATCH_MOUTH_RADII:g} mouth radius of the true landing point; a miss: none within "
          f"{ocfg.window_s:g} s. Medians and p90 over the detected pours; the volume is the one poured before t_det.", "",
          f"## By flow rate at {probe} (ml/s)", "", f"| flow (ml/s) {head}", "|---|---|---|---|"]
    def binned(edges, key, out):
        for low, high, label in bins(edges):
            d, line = row(label, [o for o in pours if _in(o[key], low, high)])
            out.append(d)
            md.append(line)

    binned(ocfg.flow_bins_ml_s, flow_key, summary["by_flow_ml_s"])
    md.append(row(f"**all >= {g['min_flow_ml_s']:g} (goal)**", goal_rows)[1])
    md.append(row("all", pours)[1])
    verdict = ("met" if goal_met else "not met") if goal["episodes"] else f"not measured (no pour of at least {g['min_flow_ml_s']:g} ml/s)"
    md += ["", f"Goal over the pours of at least {g['min_flow_ml_s']:g} ml/s: latency median <= {g['latency_median_ms']:g} ms, "
               f"p90 <= {g['latency_p90_ms']:g} ms, no miss: **{verdict}**.", "",
           f"## By stream width at {probe} (pixels: lip diameter x fx / depth)", "", f"| width (px) {head}", "|---|---|---|---|"]
    binned(ocfg.width_bins_px, width_key, summary["by_width_px"])
    md.append(row("all", pours)[1])
    md += ["", "## False onsets (valid, observed feedback while no liquid leaves the lip)", "",
           "| no-liquid video | episodes | minutes | false-onset frames | per minute |", "|---|---|---|---|---|"]
    for label, key, rows in (("before t0 (approach, pre-pour tilt)", "pre_pour", pours), ("dry pours", "dry", dry),
                             ("total", "total", pours + dry)):
        minutes = sum(o["no_liquid_s"] for o in rows) / 60.0
        frames = sum(o["false_onset_frames"] for o in rows)
        per_min = frames / minutes if minutes > 0 else None
        summary["false_onsets"][key] = {"episodes": len(rows), "minutes": minutes, "frames": frames, "per_minute": per_min}
        md.append(f"| {label} | {len(rows)} | {minutes:.2f} | {frames} | {_fmt(per_min, 2)} |")
    errors = len(results) - len(ok)
    if errors:
        md += ["", f"{errors} episode(s) failed and are not in the tables (onset.json has their errors)."]
    return summary, "\n".join(md) + "\n"


def plot_sweep(sweep: list[dict], path: Path):
    """Success rate and final landing error against the noise level (PIL only)."""
    from PIL import Image, ImageDraw

    if not sweep:
        return
    W, H = 1000, 420
    img = Image.new("RGB", (W, H), "white")
    d = ImageDraw.Draw(img)
    colors = {"static": (31, 119, 180), "linear": (255, 127, 14), "random": (44, 160, 44)}
    scen = [s for s in ("static", "linear", "random") if s in sweep[0]["scenarios"]]
    n = len(sweep)
    panels = [("success rate (%)", lambda s: s["success_pct"], 0.0, 100.0),
              ("final landing error, median (mm)", lambda s: s["final_landing_error_median_mm"], 0.0, None)]
    pw = (W - 100) // 2
    for pi, (title, get, ymin, ymax) in enumerate(panels):
        x0, y0, x1, y1 = 50 + pi * (pw + 50), 40, 50 + pi * (pw + 50) + pw - 20, H - 90
        vals = [get(row["scenarios"][s]) for row in sweep for s in scen]
        vals = [v for v in vals if v is not None]
        top = ymax if ymax is not None else 4.0 * math.ceil(max(1.0, (max(vals) if vals else 1.0) * 1.1) / 4.0)
        d.rectangle([x0, y0, x1, y1], outline=(0, 0, 0))
        d.text((x0, 15), title, fill=(0, 0, 0))
        for gi in range(5):
            yv = ymin + (top - ymin) * gi / 4
            yy = y1 - (yv - ymin) / (top - ymin) * (y1 - y0)
            d.line([x0, yy, x1, yy], fill=(225, 225, 225))
            d.text((x0 - 40, yy - 6), f"{yv:.0f}", fill=(0, 0, 0))
        xs = [x0 + 20 + i * (x1 - x0 - 40) / max(1, n - 1) for i in range(n)]
        for i, row in enumerate(sweep):
            lv = row["level"]
            d.text((xs[i] - 25, y1 + 8), f"{lv['rotation_deg']:g}deg", fill=(0, 0, 0))
            d.text((xs[i] - 25, y1 + 22), f"{lv['translation_m'] * 1000:g}mm", fill=(0, 0, 0))
            d.text((xs[i] - 25, y1 + 36), f"{lv['dropout'] * 100:g}%", fill=(0, 0, 0))
        for s in scen:
            pts = []
            for i, row in enumerate(sweep):
                v = get(row["scenarios"][s])
                if v is not None:
                    pts.append((xs[i], y1 - (v - ymin) / (top - ymin) * (y1 - y0)))
            if len(pts) > 1:
                d.line(pts, fill=colors[s], width=3)
            for (px, py) in pts:
                d.ellipse([px - 4, py - 4, px + 4, py + 4], fill=colors[s])
    lx = 60
    for s in scen:
        d.rectangle([lx, H - 25, lx + 14, H - 11], fill=colors[s])
        d.text((lx + 20, H - 25), s, fill=(0, 0, 0))
        lx += 110
    d.text((lx + 20, H - 25), "x: pose noise (rotation std / translation std / dropout)", fill=(0, 0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
