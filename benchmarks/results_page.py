"""BENCHMARKS.md, written whole from the benchmarks' result files: one section per command, each
with the command, commit, date and CPU that made its figures (docs/bench/provenance.json).

    python benchmarks/results_page.py                       # rewrite the page from the results
    python benchmarks/results_page.py --record eval --command "make eval"   # after a run

Every make target that measures something ends by recording its section, so the page holds the
latest figures only; why a setting was chosen is docs/decisions.md's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "BENCHMARKS.md"
BENCH, DOCS = ROOT / "docs" / "bench", ROOT / "docs"

INTRO = """# Benchmarks

The current figures only. Each section is rewritten by the command in its title, from the result
file it names; the line under the title says which commit, when and on which CPU. A time holds on
the CPU named beside it (this project's 2-core machines differ up to 3x); a speed claim is a ratio
of two paths measured side by side. Why each setting is what it is: `docs/decisions.md`.
"""


def _cm(x) -> str:
    return "" if x is None else f"{100 * x:.2f}"


def _pm(d: dict, scale: float = 100, fmt: str = ".2f") -> str:
    if d.get("mean") is None:
        return ""
    return f"{scale * d['mean']:{fmt}} ± {scale * (d.get('std') or 0):{fmt}}"


def bench(res: dict) -> list[str]:
    """`make bench`: the fast path against the autograd reference, queries, the filter, ingest."""
    lines = [
        "Each training row runs the same trainer step on a real fixture batch (window, sampling, `pc` "
        "bounds, loss, backward, AdamW); fast and reference updates alternate in one process.",
        "",
        "| what | reference (median) | fast (median) | ratio | notes |",
        "|---|---|---|---|---|",
    ]
    for key in ("train_paper", "train_fast_preset", "train_cpu_preset"):
        r = res.get(key)
        if not r:
            continue
        f = r["fast"]["median_s"]
        lines.append(
            f"| {r['name']} | {r['reference_default']['median_s']:.3f} s (default torch settings) | "
            f"{f:.3f} s = {1 / f:.2f} updates/s, {r['fast_points_per_s']:,.0f} points/s | "
            f"{r['ratio_vs_reference_default']:.2f}x | slowest of {len(r['fast']['runs_s'])}: "
            f"{r['fast']['max_s']:.3f} s ({r['fast']['max_s'] / f:.2f}x the median) |"
        )
        if "reference_flushed" in r:
            lines.append(
                f"| same, reference with flushed denormals | {r['reference_flushed']['median_s']:.3f} s | "
                f"{f:.3f} s | {r['ratio_vs_reference_flushed']:.2f}x | |"
            )
    for key, what in (("train_paper_shares", "paper-size"), ("train_fast_shares", "fast-preset")):
        if res.get(key):
            lines.append(
                f"| share of a {what} update (fast path) | | "
                + ", ".join(f"{k.replace('_', ' ')} {v['share'] * 100:.0f} %" for k, v in res[key].items())
                + " | | |"
            )
    b = res.get("busy_neighbour")
    if b:
        lines.append(
            f"| {b['name']} | {b['idle_mean_s']:.3f} s idle (mean) | {b['busy_mean_s']:.3f} s beside it "
            f"(mean) | {b['ratio_mean']:.2f}x slower | GOMP_SPINCOUNT={b['gomp_spincount']} (D7) |"
        )
    for q in res.get("query", []):
        lines.append(
            f"| {q['name']} | {q['reference_ms']:.3f} ms (autograd) | {q['fast_ms']:.3f} ms (numpy small-batch "
            f"{q['numpy_small_batch_ms']:.3f}, torch fused {q['torch_fused_ms']:.3f}) | {q['ratio']:.2f}x | |"
        )
    for g in res.get("ingest", []):
        lines.append(f"| {g['name']} | | {g['frames_per_s']:.1f} frames/s ({g['frames']} frames) | | |")
    e = res.get("end_to_end")
    if e:
        lines.append(
            f"| {e['name']} | | {e['wall_s']:.0f} s for a {e['sequence_s']:.1f} s sequence ({e['updates']} "
            f"updates, {e['train_updates_per_s']:.2f} updates/s) | | real-time factor {e['real_time_factor']:.1f} |"
        )
    for c in res.get("cbf", []):
        if "reference_ms" in c:
            lines.append(
                f"| {c['name']} | {c['reference_ms']:.3f} ms ({c['reference']}) | {c['fast_ms'] * 1e3:.1f} us "
                f"(closed form) | {c['ratio']:.0f}x | the same solutions to 1e-6 |"
            )
        else:
            lines.append(f"| {c['name']} | | {c['fast_ms']:.3f} ms = {c['rate_hz']:,.0f} Hz | | the paper asks >= 20 Hz |")
    for b in res.get("barriers", []):
        if "tick_with_memory_ms" in b:
            lines.append(
                f"| {b['name']} | | {b['tick_with_memory_ms']:.3f} ms with the memory's share | | tick {b['tick_ms']:.3f} ms; "
                f"integrating a {b['frame_px']} frame {b['integrate_ms']:.2f} ms; memory {b['memory_mb']:.1f} MB |"
            )
        else:
            lines.append(f"| {b['name']} | | {b['tick_ms']:.3f} ms | | |")
    return lines


def memory(res: dict) -> list[str]:
    """`make bench-memory`: peak resident memory against the keyframe budget."""
    lines = [
        f"7-Scenes redkitchen (640 x 480) written {res['loops']} times in a row, so the camera revisits the same "
        "places, trained for 3,000 updates with the CPU preset network; one process per budget, its peak "
        "VmHWM (D15).",
        "",
        "| `keyframes.max_memory_mb` | keyframes kept | evicted | keyframe store | peak resident | beside the budget |",
        "|---|---|---|---|---|---|",
    ]
    for r in res["runs"]:
        lines.append(
            f"| {r['budget_mb']:g} | {r['keyframes']} | {r['keyframes_evicted']} | {r['keyframe_mb']:.0f} MB | "
            f"{r['peak_rss_mb']:.0f} MB | {(r['peak_rss_mb'] - r['budget_mb']) / 1024:.2f} GB |"
        )
    return lines


def _sixths(r: dict) -> tuple[str, str]:
    """L1 of the worst and best sixth with their ratio, and the worst sixth's share over by 5 cm."""
    l1 = [x for x in r.get("l1_by_sixth") or [] if x is not None]
    over = [x for x in r.get("overestimated_5cm_by_sixth") or [] if x is not None]
    if not l1:
        return "", ""
    return (f"{100 * max(l1):.2f} / {100 * min(l1):.2f} ({max(l1) / max(min(l1), 1e-9):.1f}x)",
            f"{100 * max(over):.1f}" if over else "")  # fmt: skip


def accuracy(acc: dict) -> list[str]:
    """`make accuracy`: the presets against the TSDF on office0's camera paths, and the 7-Scenes residual."""
    lines = [f"{acc['wall_s'] / 60:.1f} min, two trainings at a time (so s / update is of a run beside another). "
             "Replica office0 at 1200 x 680 with D435 noise along each camera path, scored on the observed surfaces; "
             "\"over 5 cm\": the share of points 0.2-1 m out that the field overestimates by more than 5 cm; "
             "\"sixths\": the same points split by the sixth of the sequence whose frame saw them.", "",
             "| sequence | run | updates | L1 (cm) | signed (cm) | over 5 cm (%) | sixths' L1, worst / best (cm) | "
             "worst sixth over 5 cm (%) | keyframes | s / update | memory (MB) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in acc["office0"]:
        worst, over = _sixths(r)
        name = r["name"].split(" ", 1)[1] if r.get("sequence") else r["name"]
        lines.append(f"| {r.get('sequence', 'office0')} | {name} | {r['updates'] or ''} | {100 * r['l1']:.2f} | "
                     f"{100 * r['signed']:+.2f} | {100 * r['overestimated_5cm']:.1f} | {worst} | {over} | "
                     f"{r.get('keyframes') or ''} | {r['s_per_update']:.3f} | {r['memory_mb']:.1f} |")  # fmt: skip
    lines += ["", "7-Scenes redkitchen: trained on the even frames, scored on the odd ones (`rnbf eval --holdout`); "
              "thirds: the held-out frames' first, middle and last third in time.", "",
              "| run | updates | mean abs SDF at held-out depth (cm) | thirds (cm) | signed (cm) | real-time factor |",
              "|---|---|---|---|---|---|"]  # fmt: skip
    for r in acc["kitchen"]:
        rtf = "" if r.get("real_time_factor") is None else f"{r['real_time_factor']:.2f}"
        thirds = " / ".join(f"{100 * t:.2f}" for t in r.get("by_third") or [] if t is not None)
        lines.append(f"| {Path(r['run']).name} | {r['updates'] or ''} | {100 * r['mean_abs']:.2f} | {thirds} | "
                     f"{100 * r['signed']:+.2f} | {rtf} |")  # fmt: skip
    return lines


def evaluation(rows: list) -> list[str]:
    """`make eval`: Huber against L1 from the paper's exact settings (D2), beside the TSDF."""
    lines = [
        "Replica office0 poses 0-299 at half resolution with D435 noise, 100 updates at the simulated 10 Hz, "
        "geometric floor segmentation, 3 seeds; full report in `docs/eval/report.md`.",
        "",
        "| loss | visible L1, observed (cm) | same, whole mesh (cm) | signed (cm) | grad cos dist | F-score @ 5 cm | "
        "barrier L1 at the robot, observed (cm) | train time (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['loss']} ({r['seeds']} seed{'s' if r['seeds'] > 1 else ''}) | {_pm(r['visible_l1'])} | "
            f"{_pm(r['visible_l1_whole'], fmt='.1f')} | {_pm(r['signed'], fmt='.1f')} | "
            f"{_pm(r['grad_cos'], 1, '.3f')} | {_pm(r['f_score'], 1)} | {_pm(r['barrier_l1_observed'], fmt='.1f')} | "
            f"{_pm(r['wall_s'], 1, '.0f')} |"
        )
    return lines


def simulation(sim: dict) -> list[str]:
    """`make sim`: the closed loop of the paper's Table I over scenarios/, the default barrier's
    table first, then each further run make sim publishes beside it (docs/sim/NAME/sim.json)."""
    lines = _sim_table(sim, "docs/sim/")
    for extra in sorted((DOCS / "sim").glob("*/sim.json")):
        lines += ["", *_sim_table(json.loads(extra.read_text()), f"docs/sim/{extra.parent.name}/")]
    return lines


def _sim_table(sim: dict, where: str) -> list[str]:
    o = sim.get("options", {})
    lat = f", each landing {o['latency_ms']:g} ms after it began" if o.get("latency_ms") else ""
    lines = [
        f"`--barrier {o.get('barrier', 'point')}`, methods {', '.join(sim.get('methods', []))}, "
        f"{sim.get('trials_per_learned', '')} trials per learned method: {o.get('noise', '')} noise, SDF updates at "
        f"{o.get('sdf_rate', '')} Hz on the simulated clock{lat}, the CBF-QP at {o.get('rate', '')} Hz, margin "
        f"{o.get('margin', '')} m; learned methods from `--preset {o.get('preset', 'bare')}`"
        + (f" with `{' '.join(o['sets'])}`" if o.get("sets") else "")
        + f". Report, causes, paths and animations: `{where}`.",
        "",
        "| scenario | method | trials | safe % | reached % | outcomes | duration (s) | min clearance (m) | update (ms, median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sim["table"]:
        dur = "" if r["duration_mean_s"] is None else f"{r['duration_mean_s']:.1f} ± {r['duration_std_s'] or 0:.1f}"
        outcomes = ", ".join(f"{n} {k}" for k, n in r.get("outcomes", {}).items() if n)
        step = "" if r.get("sdf_step_ms") is None else f"{r['sdf_step_ms']:.0f}"
        clear = "" if r.get("min_clearance_m") is None else f"{r['min_clearance_m']:+.2f}"
        lines.append(
            f"| {r['scenario']} | {r['method']} | {r['trials']} | {r['safe_pct']:.0f} | {r['reached_pct']:.0f} | "
            f"{outcomes} | {dur} | {clear} | {step} |"
        )
    return lines


def floor(res: dict) -> list[str]:
    """`make bench-floor`: the floor masks against the mesh's floor faces."""
    lines = [
        "Ground truth: the mesh's upward faces at floor height; the pixels of all frames pooled.",
        "",
        "| data | method | floor pixels masked | other pixels masked |",
        "|---|---|---|---|",
    ]
    for key, r in res.items():
        data, method = key.split("/")
        lines.append(
            f"| {data} ({r['frames']} frames) | {method} | {100 * r['floor_masked']:.2f} % | {100 * r['other_masked']:.2f} % |"
        )
    return lines


def sweep(res: dict) -> list[str]:
    """`make bench-sweep`: the local pool at 1 and 2 cells at a time."""
    lines = [
        "The same 4-cell sweep (L1 and Huber x 2 seeds on the fixture, `rnbf train` then `rnbf eval`), from an "
        "empty work folder; `--jobs 2` runs two cells at once on one torch thread each.",
        "",
        "| sweep | `--jobs 1` | `--jobs 2` | ratio | the same results at both |",
        "|---|---|---|---|---|",
    ]
    for name, r in res.items():
        lines.append(
            f"| {name} ({r['repeats']} repeat{'s' if r['repeats'] > 1 else ''}) | {r['jobs1_s']:.1f} s | "
            f"{r['jobs2_s']:.1f} s | {r['ratio']:.2f} | {'yes' if r['same_results'] else 'no (thread count)'} |"
        )
    return lines


def rerun(res: dict) -> list[str]:
    """`make bench-rerun`: the demo training with and without a live Rerun recording."""
    m = res["median"]
    return [
        f"The demo's training, {res['repeats']} times each way, alternating.",
        "",
        "| | plain | with `--rerun` | overhead |",
        "|---|---|---|---|",
        f"| training loop (median) | {m['plain']['train_s']:.1f} s | {m['rerun']['train_s']:.1f} s | "
        f"{100 * res['overhead_train']:+.1f} % |",
        f"| time inside the recorder | | {100 * res['in_recorder_share_median']:.1f} % of the loop | |",
        f"| recording | | {res['recording_mb']:.2f} MB | |",
    ]


# (section key, title, result file, renderer), in the page's order
SECTIONS = [
    ("bench", "Speed (`make bench`)", BENCH / "bench.json", bench),
    ("memory", "Memory of a long run (`make bench-memory`)", BENCH / "memory.json", memory),
    ("accuracy", "Accuracy on travelling cameras (`make accuracy`)", DOCS / "accuracy" / "accuracy.json", accuracy),
    ("eval", "Huber against L1 on Replica office0 (`make eval`)", DOCS / "eval" / "sweep.json", evaluation),
    ("sim", "The closed loop: the paper's Table I (`make sim`)", DOCS / "sim" / "sim.json", simulation),
    ("floor", "Floor segmentation against ground truth (`make bench-floor`)", BENCH / "floor.json", floor),
    ("sweep", "Sweeps: the local pool (`make bench-sweep`)", BENCH / "sweep.json", sweep),
    ("rerun", "Rerun recordings (`make bench-rerun`)", BENCH / "rerun.json", rerun),
]


def provenance_line(p: dict | None) -> str:
    if not p:
        return "Provenance: not recorded."
    m = p["machine"]
    threads = f", {m['torch_threads']} torch thread{'s' if m['torch_threads'] > 1 else ''}" if m.get("torch_threads") else ""
    return (
        f"Command `{p['command']}` · commit `{p['commit']}` · {p['date']} · {m['cpu']}, {m['cores']} cores{threads}"
        f"{', torch ' + m['torch'] if m.get('torch') else ''}{', GPU ' + m['cuda'] if m.get('cuda') else ''}."
    )


def render() -> str:
    known = json.loads((BENCH / "provenance.json").read_text()) if (BENCH / "provenance.json").exists() else {}
    parts = [INTRO]
    for key, title, path, fn in SECTIONS:
        if not path.exists():
            continue
        body = fn(json.loads(path.read_text()))
        parts.append(
            "\n".join(
                [f"## {title}", "", provenance_line(known.get(key)), "", f"Result file: `{path.relative_to(ROOT)}`.", "", *body]
            )
            + "\n"
        )
    return "\n".join(parts)


def write_page() -> Path:
    from rnbf_cli.io import atomic_write_text

    atomic_write_text(PAGE, render())
    return PAGE


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--record", choices=[s[0] for s in SECTIONS], help="the section a command has just measured")
    ap.add_argument("--command", help="that command, as run")
    a = ap.parse_args()
    if a.record:
        from results import record

        record(a.record, a.command or f"make {a.record}")
    else:
        write_page()
    print(PAGE)


if __name__ == "__main__":
    main()
