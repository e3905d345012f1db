"""Time the parts of the 100 Hz control tick and the real-time factor (developer tool).

Runs the ``safety_tasks_hqp`` validation case and/or one harvesting episode (no video) and prints
the mean wall time per tick of each part of :meth:`harvest_sim.sim.runner.Runner.tick` (the runner's
own :class:`~harvest_sim.sim.runner.TickTiming`), the time spent outside the runner's tick (the
episode's per-tick bookkeeping, perception, planning), the real-time factor, the intermediate
controller's tracking error max |q_d − q| and the pass/fail of the validation checks.

Usage (from the repository root)::

    PYTHONPATH=. python tools/profile_tick.py                       # both
    PYTHONPATH=. python tools/profile_tick.py --case harvest --seed 0
    PYTHONPATH=. python tools/profile_tick.py --case safety --substeps 2 --iterations 10
    PYTHONPATH=. python tools/profile_tick.py --case harvest --cprofile 30
    PYTHONPATH=. python tools/profile_tick.py --case harvest --scenario harvest_row --seed 1 \
        --episode-s 60 --cprofile 40 --sort tottime      # the first station of a row

``--substeps`` and ``--iterations`` override the scenario's ``control.physics_substeps`` and the
runner's solver iterations (``harvest_sim.sim.robot.LOOP_SOLVER``) for experiments;
``--box-follows-base`` builds the harvest box on its constraint instead of as a static body
(``harvest_sim.world.scene.BOX_FOLLOWS_BASE``).

Besides the wall-clock real-time factor (the report's), the harvest case prints the CPU-time
one (simulated time / process CPU time), which other processes sharing the cores disturb less.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import pstats
import sys
import time
from typing import Any

import numpy as np


def _override(scenario: Any, substeps: int | None) -> Any:
    if substeps is None:
        return scenario
    control = scenario.control.model_copy(update={"physics_substeps": int(substeps),
                                                  "physics_rate_hz": None})
    return scenario.model_copy(update={"control": control})


def _set_iterations(iterations: int | None, residual: float | None) -> None:
    from harvest_sim.sim import robot as sim_robot

    if iterations is None and residual is None:
        return
    base = sim_robot.LOOP_SOLVER
    sim_robot.LOOP_SOLVER = dataclasses.replace(
        base,
        iterations=base.iterations if iterations is None else int(iterations),
        residual_threshold=base.residual_threshold if residual is None else float(residual))


def _breakdown(title: str, runner: Any, wall_s: float, sim_s: float,
               outside_ms: dict[str, float] | None = None) -> None:
    per = runner.timing.per_tick_ms()
    n = max(runner.timing.ticks, 1)
    print(f"\n== {title}: {runner.timing.ticks} ticks, {runner.substeps} physics substeps, "
          f"solver {getattr(runner, 'solver', None)}")
    print(f"{'part':<28}{'ms/tick':>10}")
    for key, value in per.items():
        if key != "total":
            print(f"  runner.{key:<19}{value:>10.3f}")
    print(f"  {'runner.tick total':<26}{per['total']:>10.3f}")
    for key, value in (outside_ms or {}).items():
        print(f"  {key:<26}{value:>10.3f}")
    print(f"  {'all (wall / ticks)':<26}{1e3 * wall_s / n:>10.3f}")
    print(f"real-time factor: {sim_s / wall_s:.2f} (sim {sim_s:.2f} s in {wall_s:.2f} s wall)")


def _tracking(runner: Any) -> str:
    data = runner.recorder.arrays()
    names = runner.monitor.joint_names
    idx = [runner.model.q_index(n) for n in names]
    err = np.abs(data["q_d"][:, idx] - data["q"][:, idx])
    worst = int(err.max(axis=0).argmax())
    return (f"tracking |q_d − q| over the ζ joints: max {err.max():.2e} ({names[worst]}), "
            f"median {np.median(err):.2e}")


def profile_safety(args: argparse.Namespace) -> None:
    """The safety_tasks_hqp validation case (``--short`` duration unless ``--full``)."""
    from harvest_sim.validation import load_case_scenario, simulate_case

    scenario = _override(load_case_scenario("safety_tasks_hqp"), args.substeps)
    start = time.perf_counter()
    case, arrays = simulate_case(scenario, short=not args.full)
    wall = time.perf_counter() - start
    runner = case.runner
    sim_s = runner.k * runner.dt
    loop_wall = runner.stats.wall_time_s
    _breakdown("safety_tasks_hqp", runner, loop_wall, sim_s,
               {"set-up (outside ticks)": 1e3 * (wall - loop_wall) / max(runner.k, 1)})
    print(_tracking(runner))
    checks = case.checks(arrays)
    failed = [c.name for c in checks if not c.passed]
    print(f"checks: {len(checks) - len(failed)}/{len(checks)} passed"
          + (f"; FAILED: {', '.join(failed)}" if failed else ""))


def profile_harvest(args: argparse.Namespace) -> None:
    """One harvesting episode (``harvest_single_arm`` unless ``--scenario``), no video."""
    import pybullet as p

    from harvest_sim.harvest.episode import HarvestEpisode
    from harvest_sim.scenario import load_scenario

    if args.box_follows_base:
        from harvest_sim.world import scene

        scene.BOX_FOLLOWS_BASE = True
    scenario = _override(load_scenario(args.scenario), args.substeps)
    if args.episode_s is not None:  # a bounded part of a long episode (a row)
        timeouts = scenario.harvest.timeouts.model_copy(update={"episode_s": args.episode_s})
        scenario = scenario.model_copy(update={"harvest": scenario.harvest.model_copy(
            update={"timeouts": timeouts})})
    if scenario.harvest.row is not None:  # a whole row (issue 17)
        from harvest_sim.harvest.row_episode import RowEpisode as HarvestEpisode
    client = p.connect(p.DIRECT)
    try:
        t0 = time.perf_counter()
        episode = HarvestEpisode(scenario, args.seed, client)
        build = time.perf_counter() - t0
        skills = episode.skills
        inner_tick = skills.tick
        spent = {"episode.tick": 0.0}

        def timed_tick():
            s = time.perf_counter()
            try:
                return inner_tick()
            finally:
                spent["episode.tick"] += time.perf_counter() - s

        skills.tick = timed_tick  # instance attribute: the skills' own calls go through it
        inner_roll_out = skills.roll_out
        spent["rollouts"] = 0.0

        def timed_roll_out(*a):
            s = time.perf_counter()
            try:
                return inner_roll_out(*a)
            finally:
                spent["rollouts"] += time.perf_counter() - s

        skills.roll_out = timed_roll_out
        cpu0 = time.process_time()
        results = episode.run()
        cpu = time.process_time() - cpu0
    finally:
        p.disconnect(physicsClientId=client)
    runner = episode.runner
    summ = results["summary"]
    n = max(runner.k, 1)
    runner_wall = runner.stats.wall_time_s
    wall = summ["wall_time_s"]
    outside = {
        "episode.tick bookkeeping": 1e3 * (spent["episode.tick"] - runner_wall) / n,
        # the transits' controller steps, solved ahead and replayed by the ticks
        "controller rollouts (outside ticks)": 1e3 * spent["rollouts"] / n,
        "outside ticks (perception, planning…)":
            1e3 * (wall - spent["episode.tick"] - spent["rollouts"]) / n,
    }
    _breakdown(f"{scenario.name} seed {args.seed}", runner, wall, summ["sim_time_s"], outside)
    print(f"world + controller build: {build:.2f} s (not in the episode's wall time)")
    print(f"report real_time_factor: {summ['real_time_factor']:.2f}; CPU-time real-time factor "
          f"{summ['sim_time_s'] / cpu:.2f} (sim {summ['sim_time_s']:.2f} s in {cpu:.2f} s CPU)")
    hqp = getattr(episode.controller, "hqp", None)
    if hqp is not None:
        print(f"HQP step compiled to C: {getattr(hqp, 'native_step', False)} (steps re-taken "
              f"interpreted: {getattr(hqp, 'native_step_declined', 0)}; "
              "HARVEST_SIM_NATIVE_STEP=0 switches it off)")
    print(f"max measured |q̇|/q̇_max {results['safety']['max_velocity_ratio']:.5f}")
    print(_tracking(runner))
    safety = results["safety"]
    print(f"outcome: in_box {summ['in_box']}/{summ['reachable']} truly reachable, "
          f"failures {({k: v for k, v in summ['failures'].items() if v})}, "
          f"violations {safety['violations']}, min wall gap "
          f"{safety['min_wall_distance_minus_d_min_m']}, min pair gap "
          f"{safety['min_self_collision_distance_minus_d_min_m']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=("safety", "harvest", "both"), default="both")
    parser.add_argument("--scenario", default="harvest_single_arm")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--full", action="store_true", help="full validation duration")
    parser.add_argument("--substeps", type=int, default=None)
    parser.add_argument("--iterations", type=int, default=None)
    parser.add_argument("--residual", type=float, default=None)
    parser.add_argument("--box-follows-base", action="store_true",
                        help="harvest box held by its constraint instead of static")
    parser.add_argument("--episode-s", type=float, default=None, metavar="S",
                        help="override harvest.timeouts.episode_s (bound a row episode)")
    parser.add_argument("--cprofile", type=int, default=0, metavar="N",
                        help="also print the N most expensive functions")
    parser.add_argument("--sort", default="cumulative", choices=("cumulative", "tottime"),
                        help="the cProfile listing's order")
    args = parser.parse_args(argv)
    _set_iterations(args.iterations, args.residual)
    jobs = {"safety": [profile_safety], "harvest": [profile_harvest],
            "both": [profile_safety, profile_harvest]}[args.case]
    for job in jobs:
        if args.cprofile:
            prof = cProfile.Profile()
            prof.runcall(job, args)
            pstats.Stats(prof, stream=sys.stdout).sort_stats(args.sort).print_stats(
                args.cprofile)
        else:
            job(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
