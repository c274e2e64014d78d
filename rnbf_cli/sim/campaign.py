"""`rnbf simulate`: scenarios x methods x trials, each trial a cell of the sweep runner.

    SIM/
      sim.json                 every trial's figures, the options, the executor
      report.md                Table I's form per scenario and method, the paper's numbers beside
      paths_<scenario>.png     every method's paths over the scene's floor plan
      trials/<scenario>/<method>-s<seed>/      a cell: log.txt, cell.json, trial/ (sim/outputs.py),
                                               sim.rrd with --rerun
Rerunning into SIM runs only the trials not yet complete; a trial stopped mid-way left no
trial folder and runs again. parametric and nominal do not depend on the seed (no camera, no
learning): they run once per scenario.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from rnbf_cli.errors import ConfigError
from rnbf_cli.sim.trial import LEARNED, METHODS, TrialOptions

SIM_JSON = "sim.json"
MARKER = ".rnbf-sim"  # a folder rnbf simulate made: it may resume into it, and --force may clear it
TRIAL_DIR = "trial"
RECORDING = "sim.rrd"  # a trial's Rerun recording, beside its trial folder (--rerun)


@dataclass
class Campaign:
    scenarios: list[Path]
    out: Path
    methods: list[str] = field(default_factory=lambda: ["rnbf", "isdf", "parametric", "nominal"])
    trials: int = 5
    seed: int = 0
    opts: TrialOptions = field(default_factory=TrialOptions)
    force: bool = False
    rerun: bool = False  # each trial also writes its Rerun recording, SIM/trials/.../sim.rrd

    def validate(self) -> "Campaign":
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise ConfigError(f"--method '{bad[0]}': unknown (known: {', '.join(METHODS)})")
        if not self.methods:
            raise ConfigError("--method: name at least one method")
        if not 1 <= self.trials <= 1000:
            raise ConfigError(f"--trials {self.trials}: expected 1 to 1000")
        if not self.scenarios:
            raise ConfigError("name at least one scenario file")
        self.opts.validate()
        return self


def trial_args(scenario: Path, method: str, seed: int, out: Path, o: TrialOptions) -> tuple[str, ...]:
    args = [
        "simulate-trial",
        str(scenario),
        "--method",
        method,
        "--seed",
        str(seed),
        "--out",
        str(out),
        "--barrier",
        o.barrier,
        "--noise",
        o.noise,
        "--sdf-rate",
        f"{o.sdf_rate:g}",
        "--clock",
        o.clock,
        "--rate",
        f"{o.rate:g}",
        "--margin",
        f"{o.margin:g}",
        "--gamma",
        f"{o.gamma:g}",
        "--w-weight",
        f"{o.w_weight:g}",
        "--device",
        o.device,
    ]
    if o.preset != "bare":  # named only when not the default, so earlier folders' trials stay complete
        args += ["--preset", o.preset]
    if o.latency_ms > 0:
        args += ["--latency-ms", f"{o.latency_ms:g}"]
    for s in o.sets:
        args += ["--set", s]
    return tuple(args)


def plan(c: Campaign, names: dict[Path, str]):
    """The cells, in table order: scenario, then method, then seed."""
    from rnbf_cli.sweep.cell import Cell

    cells = []
    for sc in c.scenarios:
        for m in c.methods:
            seeds = range(c.seed, c.seed + c.trials) if m in LEARNED else [c.seed]
            for s in seeds:
                folder = (c.out / "trials" / names[sc] / f"{m}-s{s}").resolve()
                args = trial_args(sc.resolve(), m, s, folder / TRIAL_DIR, c.opts)
                steps = (args + (("--rerun", str(folder / RECORDING)) if c.rerun else ()),)
                cells.append(
                    Cell(
                        f"{names[sc]}/{m}-s{s}",
                        folder,
                        steps,
                        f"{TRIAL_DIR}/trial.json",
                        {"scenario": names[sc], "method": m, "seed": s},
                    )
                )
    return cells


def simulate(c: Campaign, executor, on_progress=None) -> dict:
    from rnbf_cli.sim.scenario import load_scenario

    c.validate()
    scenarios = {p: load_scenario(p) for p in c.scenarios}
    names = {p: s.name for p, s in scenarios.items()}
    if len(set(names.values())) < len(names):
        raise ConfigError("two scenarios share a name; give each scenario file its own 'name'")
    # SIM is rnbf's own work folder: resumed when it is one, cleared with --force, never a folder of
    # something else, and no scenario file or scene mesh may lie in it (--force would delete it)
    from rnbf_cli.output import check_not_an_input, work_dir

    inputs = [*c.scenarios, *(Path(s.scene) for s in scenarios.values() if Path(s.scene).is_absolute())]
    check_not_an_input(c.out, inputs)
    for p, sc in scenarios.items():  # refuse a bad start or goal before any trial runs
        from rnbf_cli.sim.scenes import load_scene
        from rnbf_cli.sim.world import World, check_scenario

        check_scenario(World(load_scene(sc.scene, sc.up, sc.floor_height, where=str(p)), sc))
    with work_dir(c.out, c.force, marker=MARKER, kind="simulation folder", inputs=inputs):
        return _run_campaign(c, executor, scenarios, names, on_progress)


def _run_campaign(c: Campaign, executor, scenarios: dict, names: dict, on_progress) -> dict:
    from rnbf_cli.io import atomic_write_json
    from rnbf_cli.sweep.runner import raise_if_failed, run_sweep

    cells = plan(c, names)
    start = time.perf_counter()
    outcome = run_sweep(cells, executor, on_progress)
    trials = [
        _rebased(r["result"], cell.folder / TRIAL_DIR) | {"cell": r["name"]}
        for cell, r in zip(cells, outcome.records)
        if r.get("status") == "done"
    ]
    out = {
        "scenarios": {names[p]: str(p) for p in c.scenarios},
        "methods": c.methods,
        "trials_per_learned": c.trials,
        "seed": c.seed,
        "options": asdict(c.opts),
        "executor": executor.describe(),
        "run": outcome.summary(),
        "seconds": round(time.perf_counter() - start, 2),
        "trials": trials,
        "failed": [{k: r.get(k) for k in ("name", "exit_code", "error", "log")} for r in outcome.failed],
    }
    from rnbf_cli.sim.report import write_report

    out["table"] = write_report(c.out, out, scenarios)
    atomic_write_json(c.out / SIM_JSON, out)
    raise_if_failed(outcome)
    return out


def _rebased(result: dict, trial_dir: Path) -> dict:
    """A trial's summary with its files named where the trial is now (its cell may have moved
    since it ran; every file lies directly in the trial folder)."""
    files = {k: str(trial_dir / Path(v).name) for k, v in result.get("files", {}).items()}
    return result | ({"files": files} if files else {})


def run_one(
    scenario_path: Path, out: Path, opts: TrialOptions, force: bool = False, progress=None, rerun: Path | None = None
) -> dict:
    """One trial into its folder: what each cell's `rnbf simulate-trial` does. `rerun`: log the
    trial live to that Rerun recording (viz/sim_live.py)."""
    from rnbf_cli.sim.outputs import write_trial
    from rnbf_cli.sim.scenario import load_scenario
    from rnbf_cli.sim.scenes import load_scene
    from rnbf_cli.sim.trial import run_trial
    from rnbf_cli.sim.world import World, check_scenario

    opts.validate()
    sc = load_scenario(scenario_path)
    scene = load_scene(sc.scene, sc.up, sc.floor_height, where=str(scenario_path))
    world = World(scene, sc)
    check_scenario(world)
    from rnbf_cli.output import check_replaceable
    from rnbf_cli.sim.outputs import TRIAL_JSON

    check_replaceable(out, force, TRIAL_JSON, "simulation trial", "pass --force to overwrite it")
    live = None
    if rerun is not None:
        from rnbf_cli.viz.sim_live import SimRecorder

        live = SimRecorder(rerun, f"sim-{sc.name}-{opts.method}-s{opts.seed}", scene.mesh)
    try:
        summary, ticks, frames, learned = run_trial(sc, world, opts, progress, live)
    except BaseException:
        if live is not None:
            live.abandon()
        raise
    if live is not None:
        summary = summary | {"rerun": live.close()}
    return write_trial(out, summary, ticks, frames, learned, scene, force)
