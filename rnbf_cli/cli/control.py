"""`rnbf cbf-check`: the CBF-QP safety filter replayed against a trained run."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, parse_floats, print_warnings, progress, stdout


def cbf_check(
    run: Path = typer.Argument(..., help="A run folder from `rnbf train`."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Report folder (default RUN/cbf-check)."),
    gt: Optional[Path] = typer.Option(
        None,
        "--gt",
        help="Ground-truth mesh for true distances (default: the dataset's gt_mesh; without one, the final field judges).",
    ),
    field: str = typer.Option(
        "auto",
        "--field",
        help="snapshots: the SDF learnt by each moment "
        "(the run's snapshots) | final: the final SDF throughout | auto: snapshots "
        "when the run has them.",
    ),
    rate: float = typer.Option(20.0, help="Controller rate (Hz)."),
    margin: float = typer.Option(0.25, help="Safety margin (m) subtracted from the SDF."),
    gamma: float = typer.Option(1.0, help="CBF class-K gain: h' >= -gamma h."),
    lookahead: float = typer.Option(0.3, "--lookahead", help="Shifted-unicycle look-ahead a (m)."),
    gain: float = typer.Option(1.0, help="Nominal path-tracking gain (1/s)."),
    v_range: str = typer.Option("-0.5 1.0", "--v-range", help="Linear speed bounds (m/s)."),
    w_range: str = typer.Option("-1.5 1.5", "--w-range", help="Turn rate bounds (rad/s)."),
    up: Optional[str] = typer.Option(
        None, "--up", help="The plane's normal (default: the run's floor normal, else its up axis): x, -y, 'a b c' ..."
    ),
    fail_below: float = typer.Option(
        0.05, "--fail-below", help="Exit 5 when the closed-loop robot comes closer than this (m) to the true surface."
    ),
    barrier: str = typer.Option(
        "point",
        "--barrier",
        help="point: the SDF at the robot's point minus --robot-radius and --margin | body: the robot's cylinder on "
        "the floor below it, min SDF over its axis minus radius, half the sample spacing and margin (sound with a "
        "true distance) | seen: that cylinder against what the run's frames showed free, and the SDF at the point | "
        "rnbf-code: the RNBF authors' controller (margin 0.46, 15 h^5) | auto: seen (as simulate's on a map).",
    ),
    robot_radius: float = typer.Option(0.0, "--robot-radius", help="The robot's radius (m); the margin is kept beyond it."),
    robot_height: float = typer.Option(1.2, "--robot-height", help="body: the cylinder's height above the floor (m)."),
    camera_height: Optional[float] = typer.Option(
        None, "--camera-height", help="body: the robot's point above the floor (default: from the run's floor, else 1.1 m)."
    ),
    seed: int = typer.Option(0, help="Recorded in the report; the check draws no random numbers."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing report."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
):
    """Replay the CBF-QP safety filter along the recorded trajectory, closed loop and at the
    recorded poses; report barrier values, interventions, true clearance and solve times."""
    from rnbf_cli.control.cbf import CBFConfig
    from rnbf_cli.control.check import CheckOptions, cbf_check
    from rnbf_cli.errors import EXIT_CHECK_FAILED

    v_lo, v_hi = parse_floats(v_range, (2,), "--v-range")
    w_lo, w_hi = parse_floats(w_range, (2,), "--w-range")
    cbf = CBFConfig(a=lookahead, margin=margin, gamma=gamma, v_min=v_lo, v_max=v_hi, w_min=w_lo, w_max=w_hi, rate=rate, gain=gain)
    opts = CheckOptions(
        field=field,
        gt=gt,
        up=up,
        fail_below=fail_below,
        seed=seed,
        out=out,
        force=force,
        barrier=barrier,
        robot_radius=robot_radius,
        robot_height=robot_height,
        camera_height=camera_height,
    ).validate()
    with progress() as bar:
        summary = cbf_check(run, cbf, opts, progress=lambda n: _ticker(bar, n))
    emit_json(summary) if json_out else print_check(summary)
    print_warnings(summary["warnings"])
    if not summary["passed"]:
        raise typer.Exit(EXIT_CHECK_FAILED)


def _ticker(bar, total: int):
    task = bar.add_task("cbf-check", total=total, rate="")
    return lambda: bar.advance(task)


def print_check(s: dict) -> None:
    rl, cl, tm = s["recorded"], s["closed_loop"], s["timing"]
    stdout.print(
        f"cbf-check {s['run']}: {s['ticks']} ticks at {s['rate_hz']:g} Hz over {s['duration_s']:.1f} s, "
        f"field: {s['field']}, barrier: {s['barrier']}, truth: {s['truth']}"
    )
    stdout.print(
        f"  closed loop: min clearance {cl['min_clearance_m']:.3f} m, min h {cl['min_h']:.3f} m, filter "
        f"active {cl['interventions'] * 100:.1f} % of ticks, infeasible {cl['infeasible_ticks']}, tracking "
        f"error mean {cl['tracking_error_mean_m']:.3f} m / max {cl['tracking_error_max_m']:.3f} m"
    )
    stdout.print(
        f"  recorded poses: min h {rl['min_h']:.3f} m, filter would intervene {rl['would_intervene'] * 100:.1f} "
        f"% of ticks, {rl['violating_ticks']} ticks outside the CBF condition"
    )
    stdout.print(
        f"  filter step: median {tm['filter_step_ms_median']:.3f} ms, p99 {tm['filter_step_ms_p99']:.3f} ms "
        f"(up to {tm['max_rate_hz']:,.0f} Hz)"
    )
    stdout.print(
        f"  {'PASSED' if s['passed'] else 'FAILED'}: clearance {'>=' if s['passed'] else '<'} "
        f"{s['fail_below_m']} m; report: {s['report']}"
    )


def register(app: typer.Typer) -> None:
    app.command("cbf-check")(handle_errors(cbf_check))
