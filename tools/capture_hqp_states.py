"""Capture the HQP steps of one harvesting episode on which a priority level failed (developer
tool).

Runs the episode (no video) and stores, for every controller step whose returned ζ skipped a
level (``HqpResult.failed_level``: a best-effort or safe-stop step), the state q_d and every
controller parameter by name, so the steps can be solved again outside the episode (e.g.
tests/control/data/harvest_hqp_states.npz for tests/control/test_hqp_harvest_states.py).
Prints the share of such steps per level.

Usage (from the repository root)::

    PYTHONPATH=. python tools/capture_hqp_states.py harvest_single_arm --seed 0 --out states.npz
"""

from __future__ import annotations

import argparse
import collections

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True, help="output .npz")
    parser.add_argument("--limit", type=int, default=40, help="states kept (evenly spaced)")
    args = parser.parse_args(argv)

    import pybullet as p

    from control.hqp import HqpController
    from harvest_sim.episode import HarvestEpisode
    from harvest_sim.scenario import load_scenario

    failed, levels = [], collections.Counter()
    steps = [0]
    original = HqpController.step

    def step(self, q_d, params=None, **kwargs):
        res = original(self, q_d, params, **kwargs)
        steps[0] += 1
        if res.failed_level is not None:
            levels[self.level_names[res.failed_level]] += 1
            failed.append((np.array(q_d, float), self.param_vector))
        return res

    HqpController.step = step
    client = p.connect(p.DIRECT)
    try:
        episode = HarvestEpisode(load_scenario(args.scenario), args.seed, client)
        episode.run()
    finally:
        HqpController.step = original
        p.disconnect(physicsClientId=client)
    ctrl = episode.hqp
    print(f"{args.scenario} seed {args.seed}: {len(failed)} of {steps[0]} controller steps "
          f"({100.0 * len(failed) / max(steps[0], 1):.2f} %) skipped a level: {dict(levels)}")
    keep = np.unique(np.linspace(0, len(failed) - 1, min(args.limit, len(failed))).astype(int))
    chosen = [failed[i] for i in keep] if failed else []
    names = ctrl.param_names
    slices = [ctrl.ctx.params.slice(n) for n in names]
    out = {"q_d": np.array([q for q, _ in chosen]), "q_names": np.array(ctrl.model.q_names),
           "param_names": np.array(names)}
    for name, sl in zip(names, slices):
        out[f"p:{name}"] = np.array([pv[sl] for _, pv in chosen])
    np.savez_compressed(args.out, **out)
    print(f"wrote {len(chosen)} states to {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
