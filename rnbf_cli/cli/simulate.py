"""`rnbf simulate`: the closed loop from a mesh; `rnbf simulate-trial` (hidden): one of its trials."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from rnbf_cli.cli.common import emit_json, handle_errors, progress, stdout
from rnbf_cli.cli.sweep import EXECUTOR_HELP, _cell_bar, _executor

METHOD_HELP = (
    "rnbf (Huber, floor segmented), isdf (L1, no floor segmentation), tsdf (a TSDF fused online from "
    "the same frames, floor segmented), parametric (the scene's true SDF), nominal (no filter); "
    "comma-separated."
)
BARRIER_HELP = (
    "auto (default): body for parametric, seen for the maps built from the frames | "
    "body: the min SDF over the robot's axis from the floor to its top, minus its radius, half "
    "the sample spacing and --margin (sound with a true distance) | seen: the distance to space the frames "
    "have not shown free over the robot's height band (control/seen.py), and the SDF at the camera, the "
    "smaller | point: the SDF at the camera minus "
    "radius and margin (the paper's; blind to obstacles lower than the camera) | rnbf-code: the RNBF "
    "authors' controller (SDF x cos elevation, margin 0.46, 15 h^5, a 0.5 s loop reading the field at the "
    "last trained frame's pose)."
)
LATENCY_HELP = (
    "Under the sim clock: each SDF update reaches the controller this long after it began, and the next "
    "waits for it (a simulated delay, deterministic; take it from the preset's measured update time)."
)


PRESET_HELP = (
    "The learned methods' starting config: bare (the paper's exact settings, as its Table I), paper or "
    "fast (as rnbf train --preset); the method's loss and floor, then --set, on top."
)


def _options(
    barrier, noise, sdf_rate, clock, latency_ms, rate, margin, gamma, w_weight, sets, device, preset, method="rnbf", seed=0
):
    from rnbf_cli.sim.trial import TrialOptions

    return TrialOptions(
        latency_ms=latency_ms,
        method=method,
        seed=seed,
        barrier=barrier,
        noise=noise,
        sdf_rate=sdf_rate,
        clock=clock,
        rate=rate,
        margin=margin,
        gamma=gamma,
        w_weight=w_weight,
        preset=preset,
        sets=list(sets or []),
        device=device,
    ).validate()


def simulate(
    scenarios: List[Path] = typer.Argument(..., help="Scenario YAML files (see scenarios/)."),
    out: Path = typer.Option(
        ..., "--out", "-o", help="The simulation folder; rerunning into it runs only the trials not yet complete."
    ),
    method: str = typer.Option("rnbf,isdf,parametric,nominal", "--method", help=METHOD_HELP),
    trials: int = typer.Option(5, "--trials", help="Trials (seeds) per learned method."),
    seed: int = typer.Option(0, "--seed", help="The first trial's seed (noise and training)."),
    barrier: str = typer.Option("auto", "--barrier", help=BARRIER_HELP),
    noise: str = typer.Option("d435", "--noise", help="Depth noise: none, kinect, d435 or a YAML file."),
    sdf_rate: float = typer.Option(10.0, "--sdf-rate", help="SDF updates per simulated second."),
    clock: str = typer.Option(
        "sim",
        "--clock",
        help="sim: updates take no simulated time (deterministic) | wall: each update lands after its measured compute time.",
    ),
    latency_ms: float = typer.Option(0.0, "--latency-ms", help=LATENCY_HELP),
    rate: float = typer.Option(20.0, "--rate", help="Controller rate (Hz)."),
    margin: float = typer.Option(0.1, "--margin", help="Metres kept beyond the robot's radius."),
    gamma: float = typer.Option(1.0, "--gamma", help="CBF gain: h' >= -gamma h."),
    w_weight: float = typer.Option(1e-4, "--w-weight", help="QP cost of turning against braking."),
    preset: str = typer.Option("bare", "--preset", help=PRESET_HELP),
    sets: Optional[List[str]] = typer.Option(None, "--set", help="Config overrides for the learned methods."),
    device: str = typer.Option("cpu", "--device", help="Torch device of the learned methods (cpu, cuda)."),
    executor: str = typer.Option("local", "--executor", help=EXECUTOR_HELP),
    jobs: int = typer.Option(1, "--jobs", help="local: trials at a time (the cores are split between them)."),
    cpus_per_task: int = typer.Option(1, "--cpus-per-task", help="ray: CPUs per trial."),
    ray_address: Optional[str] = typer.Option(None, "--ray-address", help="ray: join this cluster."),
    rerun: bool = typer.Option(
        False,
        "--rerun",
        help="Each trial also logs itself live to a Rerun recording "
        "(SIM/trials/SCENARIO/METHOD-sSEED/sim.rrd; needs rnbf[view]).",
    ),
    force: bool = typer.Option(False, "--force", help="Clear an earlier simulation folder and start over."),
    as_json: bool = typer.Option(False, "--json", help="Print sim.json's content on stdout."),
):
    """Closed loop from a mesh: a robot drives to its goal, its camera feeds the online SDF, and
    the CBF-QP on that SDF filters every input. Writes sim.json, report.md and path figures."""
    from rnbf_cli.sim.campaign import Campaign
    from rnbf_cli.sim.campaign import simulate as run

    opts = _options(barrier, noise, sdf_rate, clock, latency_ms, rate, margin, gamma, w_weight, sets, device, preset)
    c = Campaign(
        scenarios=[Path(s) for s in scenarios],
        out=out,
        methods=[m.strip() for m in method.split(",") if m.strip()],
        trials=trials,
        seed=seed,
        opts=opts,
        force=force,
        rerun=rerun,
    )
    ex = _executor(executor, jobs, cpus_per_task, ray_address, device)
    with progress() as bar:
        res = run(c, ex, _cell_bar(bar))
    emit_json(res) if as_json else print_table(res, out)


def print_table(res: dict, out: Path) -> None:
    for r in res["table"]:
        dur = "–" if r["duration_mean_s"] is None else f"{r['duration_mean_s']:.1f} s"
        stdout.print(
            f"{r['scenario']:<18} {r['method']:<11} safe {r['safe_pct']:5.0f} %  reached "
            f"{r['reached_pct']:5.0f} %  duration {dur}  ({r['trials']} trials)"
        )
    stdout.print(f"report: {out / 'report.md'}")


def simulate_trial(
    scenario: Path = typer.Argument(...),
    out: Path = typer.Option(..., "--out"),
    method: str = typer.Option("rnbf", "--method"),
    seed: int = typer.Option(0, "--seed"),
    barrier: str = typer.Option("auto", "--barrier"),
    noise: str = typer.Option("d435", "--noise"),
    sdf_rate: float = typer.Option(10.0, "--sdf-rate"),
    clock: str = typer.Option("sim", "--clock"),
    latency_ms: float = typer.Option(0.0, "--latency-ms"),
    rate: float = typer.Option(20.0, "--rate"),
    margin: float = typer.Option(0.1, "--margin"),
    gamma: float = typer.Option(1.0, "--gamma"),
    w_weight: float = typer.Option(1e-4, "--w-weight"),
    preset: str = typer.Option("bare", "--preset"),
    sets: Optional[List[str]] = typer.Option(None, "--set"),
    device: str = typer.Option("cpu", "--device"),
    rerun: Optional[Path] = typer.Option(None, "--rerun"),
    force: bool = typer.Option(False, "--force"),
    as_json: bool = typer.Option(False, "--json"),
):
    """One trial of `rnbf simulate` into its own folder (what each of its cells runs)."""
    from rnbf_cli.sim.campaign import run_one

    opts = _options(
        barrier, noise, sdf_rate, clock, latency_ms, rate, margin, gamma, w_weight, sets, device, preset, method, seed
    )
    res = run_one(scenario, out, opts, force, rerun=rerun)
    if as_json:
        emit_json(res)
    else:
        stdout.print(
            f"{res['scenario']} {res['method']} seed {res['seed']}: {res['outcome']}; "
            f"min clearance {res['min_clearance_m']:.3f} m; {out / 'trial.json'}"
        )


def register(app: typer.Typer) -> None:
    app.command("simulate")(handle_errors(simulate))
    app.command("simulate-trial", hidden=True)(handle_errors(simulate_trial))
