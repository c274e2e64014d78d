"""The simulation's report: Table I's form (safe %, reached %, duration) per scenario and method,
the paper's numbers beside it, a top-down figure of every method's paths per scenario, and the
animation of one neural trial per scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np

# Table I of the paper (10 trials each): safe %, reached %, duration (s); it reports its scenario 1
# alone, which hospital-1-column follows (down the corridor, past the column, into the ward)
PAPER_SCENARIO = "hospital-1-column"
PAPER = {"rnbf": (100, 100, 36.7), "parametric": (100, 100, 29.0), "isdf": (0, 0, None)}
STALL_WINDOW_S = 10.0  # a timed-out trial's last seconds, read for why it did not arrive
AT_BARRIER_M = 0.05  # h below this: the filter is holding the robot at its barrier
COLOURS = {"rnbf": "tab:green", "isdf": "tab:red", "tsdf": "tab:orange", "parametric": "tab:blue", "nominal": "0.4"}


# what each barrier sees, said under the table (README, rnbf simulate, has the reasons)
BARRIER_NOTES = {
    "point": "The `point` barrier reads the field at the camera, on the robot's axis: where every ray starts, "
    "so a learned field is best known there, but an obstacle lower than the camera (a cart, a bed) counts "
    "only by its distance at that height, and the floor never comes near.",
    "body": "The `body` barrier takes the minimum over the robot's axis from the floor to its top, less the radius "
    "and half the sample spacing: with a true distance, h >= 0 keeps every obstacle out of the robot's cylinder. "
    "Its lower samples lie where a forward camera has not looked (the robot's own footprint), so a learned "
    "field answers there by extrapolation.",
    "seen": "The `seen` barrier keeps the robot's cylinder in columns its frames showed free over its whole "
    "height (a voxel memory, control/seen.py; the robot's footprint and the strip ahead of it, which the camera "
    "cannot see from the start, taken as clear), and the field at the camera beside it.",
    "auto": "Barrier `auto`: `body` for parametric (the true distance), `seen` for the methods that map the "
    "frames. The `body` barrier takes the minimum over the robot's axis from the floor to its top, less the "
    "radius and half the sample spacing: with a true distance, h >= 0 keeps every obstacle out of the robot's "
    "cylinder. The `seen` barrier keeps the cylinder in columns the frames showed free over its whole height "
    "(a voxel memory, control/seen.py; the robot's footprint and the strip ahead of it, which the camera cannot "
    "see from the start, taken as clear), and the field at the camera beside it: below the camera a forward "
    "camera's map is a guess.",
    "rnbf-code": "The `rnbf-code` barrier is the RNBF authors' controller: the SDF at the camera times the cosine "
    "of its gradient's elevation, margin 0.46, alpha(h) = 15 h^5, stop when infeasible.",
}


# why Table I finds iSDF failing and RNBF not, and what of it our scenes can and cannot show
TABLE_I_NOTE = (
    "Table I finds iSDF failing where RNBF does not, under the authors' barrier (`--barrier rnbf-code`): the "
    "field at the camera times the cosine of its gradient's elevation, read every 0.5 s at the last trained "
    "frame's pose. iSDF's field keeps the floor as a surface, so near it the gradient tilts up and its in-plane "
    "part, normalised to unit length, is short and erratic; RNBF's has no floor, and its gradient points away "
    "from walls and obstacles. `make sim` runs that loop once per method and scenario (docs/sim/rnbf-code), "
    "where a paragraph measured from its trials says whether these scenes show the gap, and why. Under "
    "`point`, `body` and `seen` the floor binds "
    "nothing (1.1 m below the camera, beyond radius plus margin; `body` and `seen` stop above it). Ours, not "
    "the paper's: the scenes, routes and timeouts, hence the durations; the number of trials; the update "
    "time (the preset's on this CPU, through `--latency-ms`, not a GPU's), which the 0.5 s hold and the "
    "stale pose make matter more."
)


OUTCOMES = ("reached", "collided", "timeout", "left the scene", "refused", "failed")


def table(trials: list[dict], scenarios: list[str], methods: list[str], failed: list[dict] = ()) -> list[dict]:
    """Per scenario and method: Table I's figures over every trial, those that did not run
    included: a trial the scenario refused (exit 2, e.g. an obstacle hidden in the seen barrier's
    start pad) never moved, so it counts as safe and not reached; one that failed otherwise
    counts as neither."""
    rows = []
    for sc in scenarios:
        for m in methods:
            ts = [t for t in trials if t["scenario"] == sc and t["method"] == m]
            gone = [f for f in failed if str(f.get("name", "")).startswith(f"{sc}/{m}-s")]
            refused = sum(f.get("exit_code") == 2 for f in gone)
            if not ts and not gone:
                continue
            n = len(ts) + len(gone)
            dur = [t["duration_s"] for t in ts if t["duration_s"] is not None]
            err = [t["sdf_error_mean_m"] for t in ts if t.get("sdf_error_mean_m") is not None]
            steps = [t["sdf_step_ms_median"] for t in ts if t.get("sdf_step_ms_median") is not None]
            up = [t["camera_gradient_up_share"] for t in ts if t.get("camera_gradient_up_share") is not None]
            cam = [t["true_at_camera_median_m"] for t in ts if t.get("true_at_camera_median_m") is not None]
            outcomes = {o: sum(t["outcome"] == o for t in ts) for o in OUTCOMES[:4]}
            rows.append(
                {
                    "scenario": sc,
                    "method": m,
                    "trials": n,
                    "safe_pct": 100.0 * (sum(t["safe"] for t in ts) + refused) / n,
                    "reached_pct": 100.0 * sum(t["reached"] for t in ts) / n,
                    "duration_mean_s": float(np.mean(dur)) if dur else None,
                    "duration_std_s": float(np.std(dur)) if dur else None,
                    "min_clearance_m": float(min(t["min_clearance_m"] for t in ts)) if ts else None,
                    "interventions": float(np.mean([t["interventions"] for t in ts])) if ts else None,
                    "infeasible_ticks": float(np.mean([t["infeasible_ticks"] for t in ts])) if ts else None,
                    "outcomes": outcomes | {"refused": refused, "failed": len(gone) - refused},
                    "sdf_error_mean_m": float(np.mean(err)) if err else None,
                    "sdf_step_ms": float(np.median(steps)) if steps else None,
                    "gradient_up_pct": 100.0 * float(np.mean(up)) if up else None,
                    "true_at_camera_m": float(np.median(cam)) if cam else None,
                }
            )
    return rows


def floor_pull_lines(rows: list[dict]) -> list[str]:
    """Table I's mechanism, measured: per learned method over all its rows, its safe and reached
    trials, and how often its field's gradient at the camera pointed over 45 degrees out of the
    plane (the floor the nearest surface it knows) beside the true distance there; then Table
    I's own scenario alone. Only where both rnbf and isdf ran."""
    per = {}
    for m in ("rnbf", "isdf"):
        rs = [r for r in rows if r["method"] == m and r.get("gradient_up_pct") is not None]
        if not rs:
            return []
        n = sum(r["trials"] for r in rs)
        safe = sum(r["safe_pct"] * r["trials"] / 100 for r in rs)
        reached = sum(r["reached_pct"] * r["trials"] / 100 for r in rs)
        per[m] = (n, safe, reached, float(np.mean([r["gradient_up_pct"] for r in rs])))
    cam = [r["true_at_camera_m"] for r in rows if r.get("true_at_camera_m") is not None]
    text = "; ".join(
        f"{m} safe in {safe:.0f} and reached in {reached:.0f} of {n}, its gradient at the camera over 45 degrees "
        f"out of the plane at {up:.0f} % of the moving ticks"
        for m, (n, safe, reached, up) in per.items()
    )
    (n_r, _, reached_r, up_r), (n_i, _, reached_i, up_i) = per["rnbf"], per["isdf"]
    gap = reached_r / n_r - reached_i / n_i >= 0.5  # Table I: 100 against 0
    why = (
        "Over all scenarios Table I's gap shows."
        if gap
        else "Over all scenarios Table I's gap does not show. The floor binds iSDF's barrier only where it is the "
        "nearest surface from the camera (there cos(elevation) is near 0 and h near -0.46); along these routes a "
        f"wall or an obstacle is mostly nearer (the true distance at the camera, each row's median, {min(cam):.2f}-"
        f"{max(cam):.2f} m), and iSDF's gradient points out of the plane at {up_i:.0f} % of its ticks against "
        f"RNBF's {up_r:.0f} %."
    )
    own = {r["method"]: r for r in rows if r["scenario"] == PAPER_SCENARIO and r["method"] in per}
    if len(own) == 2:
        said = [
            f"{m} safe in {r['safe_pct']:.0f} % and reached in {r['reached_pct']:.0f} % of {r['trials']} "
            f"(out of the plane at {r['gradient_up_pct']:.0f} %)"
            for m, r in own.items()
        ]
        why += f" On Table I's scenario ({PAPER_SCENARIO}): " + "; ".join(said) + "."
    return [f"Measured under this barrier: {text}. {why}", ""]


def contact_lines(trials: list[dict], rows: list[dict]) -> list[str]:
    """Where the collided trials touched (trial.json's `closest`): the heights above the floor at
    which the obstacle entered the robot's cylinder, and its true distance at the camera's height,
    where the `point` barrier reads the field. Per scenario and method, over its collided trials."""
    out = []
    for r in rows:
        hit = [
            t["closest"]
            for t in trials
            if t["scenario"] == r["scenario"]
            and t["method"] == r["method"]
            and t["outcome"] == "collided"
            and t.get("closest", {}).get("contact_heights_m")
        ]
        if hit:
            lo, hi = min(c["contact_heights_m"][0] for c in hit), max(c["contact_heights_m"][1] for c in hit)
            cam = sorted(f"{c['true_at_camera_m']:.2f}" for c in hit)
            cam = cam[0] if cam[0] == cam[-1] else f"{cam[0]}-{cam[-1]}"
            out.append(
                f"- {r['scenario']}, {r['method']} ({len(hit)} collided): the obstacle entered the robot "
                f"between {lo:.2f} and {hi:.2f} m above the floor; at the camera's height "
                f"({hit[0]['camera_height_m']:g} m) it was {cam} m from the axis."
            )
    return ["Where the collisions touched:", *out, ""] if out else []


def timeout_lines(trials: list[dict], margin: float) -> list[str]:
    """Why each timed-out trial did not arrive, from its ticks: where it ended, how far it moved in
    its last STALL_WINDOW_S, how often it sat at the barrier, which term held it (the seen
    barrier's memory, space not yet seen free, or the field at the camera), and how often the
    filter's step guard overrode the QP there."""
    out = []
    for t in sorted(trials, key=lambda t: (t["scenario"], t["method"], t["seed"])):
        if t["outcome"] != "timeout" or "ticks" not in t.get("files", {}) or not Path(t["files"]["ticks"]).exists():
            continue
        z = np.load(t["files"]["ticks"])
        name = f"- {t['scenario']}, {t['method']} seed {t['seed']}: "
        if t["path_length_m"] < 0.1:
            out.append(name + "never left its start.")
            continue
        last = z["t"] >= z["t"][-1] - STALL_WINDOW_S
        xy = np.stack([z["x"][last], z["y"][last]], 1)
        moved = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
        at = float(np.mean(z["h"][last] < AT_BARRIER_M))
        why = ""
        if "seen_clear" in z and np.isfinite(z["seen_clear"][last]).all():
            memory = np.isclose(z["h"][last], z["seen_clear"][last] - margin, atol=1e-6)
            why = f"; the memory (space not yet seen free) bound h at {np.mean(memory):.0%} of them"
        if "guarded" in z and z["guarded"][last].any():
            why += f"; the step guard replaced the QP's input at {np.mean(z['guarded'][last] > 0):.0%}"
        out.append(
            name + f"timed out {t['final_goal_distance_m']:.1f} m from the goal at ({xy[-1, 0]:.1f}, {xy[-1, 1]:.1f}); "
            f"in its last {STALL_WINDOW_S:g} s it moved {moved:.1f} m, at the barrier (h < {100 * AT_BARRIER_M:g} cm) "
            f"{at:.0%} of the ticks{why}."
        )
    return ["Why the timeouts did not arrive:", *out, ""] if out else []


def _fmt(v, spec="{:.1f}", none="–"):
    return none if v is None else spec.format(v)


def write_report(out: Path, sim: dict, scenarios: dict) -> list[dict]:
    from rnbf_cli.io import atomic_write_text

    names = [s.name for s in scenarios.values()]
    rows = table(sim["trials"], names, sim["methods"], sim.get("failed", []))
    o = sim["options"]
    clock = (
        "wall: an update lands after its measured compute time"
        if o["clock"] != "sim"
        else f"simulated: an update lands {o['latency_ms']:g} ms after it began"
        if o.get("latency_ms")
        else "simulated: an update takes no time on the timeline"
    )
    last_seed = sim["seed"] + sim["trials_per_learned"] - 1
    lines = [
        "# Closed-loop simulation",
        "",
        f"Barrier `{o['barrier']}`, noise `{o['noise']}`, learned methods from the "
        f"`{o.get('preset', 'bare')}` preset, SDF updates at {o['sdf_rate']:g} Hz on the "
        f"`{o['clock']}` clock ({clock}), CBF-QP at {o['rate']:g} Hz, margin {o['margin']:g} m beyond the "
        f"robot's radius, {sim['trials_per_learned']} trials per learned method (seeds {sim['seed']}.."
        f"{last_seed}); parametric and nominal do not depend on the seed and run once.",
        "",
        "| scenario | method | trials | safe % | reached % | duration (s) | outcomes | min clearance (m) "
        "| interventions | infeasible ticks | SDF error at robot (m) | paper (Table I): safe / reached / duration |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        dur = "–" if r["duration_mean_s"] is None else f"{r['duration_mean_s']:.1f} ± {r['duration_std_s']:.1f}"
        p = PAPER.get(r["method"]) if r["scenario"] == PAPER_SCENARIO else None
        paper = "–" if p is None else f"{p[0]} / {p[1]} / {_fmt(p[2])}"
        outcomes = ", ".join(f"{n} {o}" for o, n in r["outcomes"].items() if n)
        share = None if r["interventions"] is None else 100 * r["interventions"]
        lines.append(
            f"| {r['scenario']} | {r['method']} | {r['trials']} | {r['safe_pct']:.0f} | {r['reached_pct']:.0f} "
            f"| {dur} | {outcomes} | {_fmt(r['min_clearance_m'], '{:.3f}')} | {_fmt(share, '{:.0f} %')} "
            f"| {_fmt(r['infeasible_ticks'], '{:.0f}')} | {_fmt(r['sdf_error_mean_m'], '{:.3f}')} | {paper} |"
        )
    lines += _notes(rows, o, names)
    lines += contact_lines(sim["trials"], rows)
    lines += timeout_lines(sim["trials"], o["margin"])
    for sc in scenarios.values():
        png = out / f"paths_{sc.name}.png"
        plot_paths(png, sc, [t for t in sim["trials"] if t["scenario"] == sc.name])
        lines.append(f"![paths in {sc.name}]({png.name})")
    lines += _movies(out, sim["trials"], scenarios)
    if sim.get("failed"):
        lines += ["", "Refused or failed trials (their logs):"]
        lines += [f"- {f['name']}: {f['error']} ({f['log']})" for f in sim["failed"]]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    return rows


def _notes(rows: list[dict], o: dict, names: list[str]) -> list[str]:
    """What stands under the table: the barrier, the measured update time beside the latency
    used, Table I's finding where its scenario ran, and what the columns mean."""
    lines: list[str] = []
    lines += ["", BARRIER_NOTES.get(o["barrier"], ""), ""]
    steps = [r["sdf_step_ms"] for r in rows if r["sdf_step_ms"] is not None]
    if steps:
        lines += [
            f"The learned maps' updates took {min(steps):.0f}-{max(steps):.0f} ms (each row's median of its "
            f"trials' medians, wall clock, each trial on one thread beside the others); the latency model "
            f"delayed each by {o.get('latency_ms', 0):g} ms.",
            "",
        ]
    if PAPER_SCENARIO in names:
        lines += [
            f"The paper's Table I reports its scenario 1 alone: its figures stand on the {PAPER_SCENARIO} rows.",
            "",
            TABLE_I_NOTE,
            "",
        ]
    lines += floor_pull_lines(rows)
    lines += [
        "Safe: no obstacle surface (the floor excluded) inside the robot's cylinder at any tick; a "
        "collision ends the trial. Reached: within the goal tolerance before the timeout. Duration: from "
        "the end of the start wait to the goal, over the trials that reached it. Interventions: the share "
        "of moving ticks where the filter changed the nominal input. SDF error: mean |learned - true| "
        "distance from the robot's axis along its path, where the true distance is under 2 m. A trial "
        "that leaves the scene's bounds ends there (not reached).",
        "",
    ]
    return lines


def _movies(out: Path, trials: list[dict], scenarios: dict) -> list[str]:
    """Per scenario, the animation of its first neural trial (rnbf before isdf, lowest seed):
    camera, learnt SDF slice and path (sim/movie.py)."""
    from rnbf_cli.sim.movie import write_trial_movie

    lines = []
    for sc in scenarios.values():
        ts = sorted(
            (t for t in trials if t["scenario"] == sc.name and t["method"] in ("rnbf", "isdf") and "run" in t.get("files", {})),
            key=lambda t: (t["method"] != "rnbf", t["seed"]),
        )
        if ts:
            gif = out / f"movie_{sc.name}.gif"
            write_trial_movie(Path(ts[0]["files"]["run"]).parent, sc, gif)
            lines.append(f"![{ts[0]['method']} seed {ts[0]['seed']} in {sc.name}]({gif.name})")
    return lines


def _resample(xy: np.ndarray, n: int = 100) -> np.ndarray:
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    if s[-1] <= 0:
        return np.repeat(xy[:1], n, 0)
    u = np.linspace(0, s[-1], n)
    return np.stack([np.interp(u, s, xy[:, 0]), np.interp(u, s, xy[:, 1])], 1)


def plot_paths(png: Path, scenario, trials: list[dict]) -> None:
    """Obstacle footprints (from the true distance over the robot's height), every trial's path,
    and for learned methods their mean path with a tube one standard deviation wide."""
    from matplotlib.patches import Circle

    from rnbf_cli.plots import save_png, subplots
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.world import AXIS_STEP, World

    world = World(load_scene(scenario.scene, scenario.up, scenario.floor_height), scenario)
    paths = {}
    for t in trials:
        z = np.load(t["files"]["ticks"])
        paths.setdefault(t["method"], []).append((np.stack([z["x"], z["y"]], 1), t["outcome"]))
    pts = np.concatenate([p for v in paths.values() for p, _ in v] + [np.array([scenario.start[:2], scenario.goal])])
    lo, hi = pts.min(0) - 1.5, pts.max(0) + 1.5
    n = 220
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], int(n * (hi[1] - lo[1]) / (hi[0] - lo[0])) + 2))
    base = world.frame.to_world(np.stack([gx.ravel(), gy.ravel()], 1))
    d = world.axis_distances(base)  # from a robot's axis standing at each cell, as World.clearance
    step = (hi[0] - lo[0]) / n
    shade = np.where(d < max(step, AXIS_STEP / 2), 1.0, np.where(d < scenario.robot.radius, 0.45, 0.0))
    fig, ax = subplots(figsize=(8, 6))  # obstacles dark, where the robot's centre collides light
    ax.imshow(
        shade.reshape(gx.shape),
        origin="lower",
        extent=(lo[0], hi[0], gy.min(), gy.max()),
        cmap="Greys",
        vmin=0,
        vmax=1.6,
        interpolation="nearest",
    )
    for m, ps in paths.items():
        c = COLOURS.get(m, "k")
        for i, (p, outcome) in enumerate(ps):
            ax.plot(p[:, 0], p[:, 1], "-", color=c, lw=0.8, alpha=0.5, label=m if i == 0 else None)
            if outcome == "collided":
                ax.plot(*p[-1], "x", color=c, ms=9, mew=2)
        if len(ps) > 1:
            rs = np.stack([_resample(p) for p, _ in ps])
            mean, sd = rs.mean(0), np.linalg.norm(rs.std(0), axis=1)
            d = np.gradient(mean, axis=0)
            nrm = np.stack([-d[:, 1], d[:, 0]], 1) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)[:, None]
            band = np.concatenate([mean + nrm * sd[:, None], (mean - nrm * sd[:, None])[::-1]])
            ax.fill(band[:, 0], band[:, 1], color=c, alpha=0.2, lw=0)
            ax.plot(mean[:, 0], mean[:, 1], "-", color=c, lw=2.2)
    ax.plot(*scenario.start[:2], "o", color="k", ms=7, label="start")
    ax.add_patch(Circle(scenario.goal, scenario.goal_tolerance, color="gold", alpha=0.6, label="goal"))
    ax.set_aspect("equal")
    ax.set_xlim(lo[0], hi[0])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(
        f"{scenario.name}: paths (x: collision; tube: one standard deviation; light grey: where the "
        "robot's centre would collide)",
        fontsize=9,
    )
    save_png(fig, png, dpi=110, bbox_inches="tight")
