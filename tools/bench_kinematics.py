"""Time RobotModel Jacobian calls for both TCP frames, against PyBullet's calculateJacobian.

Usage (from the repository root):
    PYTHONPATH=. python tools/bench_kinematics.py [--robot farming_robot] [--calls 1000] [--seed 0]

Variants, timed round-robin in the same loop (the order rotating every call) so that machine
drift and cold caches hit all of them alike:
  one_call   model.frame_jacobians([tcp_left, tcp_right], q)      (one compiled CasADi call)
  kin_call   model.frame_kinematics([tcp_left, tcp_right], q)     (poses + Jacobians, one call)
  two_calls  model.frame_jacobian(tcp_left, q); model.frame_jacobian(tcp_right, q)
  casadi_dm  the same one-call Function called the plain way, f(q) → DM → np.asarray
  pybullet   two p.calculateJacobian calls (link-origin Jacobians w.r.t. q̇ in PyBullet's order)
Prints the median and the 99th percentile per call [µs] and the ratios of the medians.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from control.kinematics import RobotModel
from control.resources import robot_names


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    names = robot_names()
    parser.add_argument("--robot", default="farming_robot" if "farming_robot" in names else None,
                        help=f"robot under assets/robots ({', '.join(names)})")
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.robot is None:
        parser.error("no robot under assets/robots; pass --robot")

    model = RobotModel.load(args.robot)
    frames = [model.tcp_frame("left"), model.tcp_frame("right")]
    rng = np.random.default_rng(args.seed)
    lo, hi = model.q_lower.copy(), model.q_upper.copy()
    unbounded = ~np.isfinite(lo) | ~np.isfinite(hi)
    lo[unbounded], hi[unbounded] = -np.pi, np.pi
    qs = rng.uniform(lo, hi, size=(args.calls, model.nq))

    bc = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
    body = bc.loadURDF(str(model.urdf_path), useFixedBase=True)
    infos = [bc.getJointInfo(body, i) for i in range(bc.getNumJoints(body))]
    link_index = {info[12].decode(): i for i, info in enumerate(infos)}
    movable_cols = [model.q_index(info[1].decode()) for info in infos
                    if info[2] != pybullet.JOINT_FIXED]
    zeros = [0.0] * len(movable_cols)

    # warm-up builds and caches every compiled Function
    model.frame_jacobians(frames, qs[0])
    model.frame_kinematics(frames, qs[0])
    for f in frames:
        model.frame_jacobian(f, qs[0])
    fast = model._get_fast(("multijac", *frames))  # noqa: SLF001 - benchmark of the internals
    plain = fast.function

    def one_call(q):
        return model.frame_jacobians(frames, q)

    def kin_call(q):
        return model.frame_kinematics(frames, q)

    def two_calls(q):
        return [model.frame_jacobian(f, q) for f in frames]

    def casadi_dm(q):
        return [np.asarray(x) for x in plain(q)]

    def pyb(q):
        q_pb = [float(q[c]) for c in movable_cols]
        return [bc.calculateJacobian(body, link_index[f], [0.0, 0.0, 0.0], q_pb, zeros, zeros)
                for f in frames]

    variants = {"one_call": one_call, "kin_call": kin_call, "two_calls": two_calls,
                "casadi_dm": casadi_dm, "pybullet": pyb}
    times = {k: np.empty(args.calls) for k in variants}
    clock = time.perf_counter
    keys = list(variants)
    for n, q in enumerate(qs):
        # rotate the order every call: the first variant of a round pays for cold caches
        for key in keys[n % len(keys):] + keys[: n % len(keys)]:
            fn = variants[key]
            t0 = clock()
            fn(q)
            times[key][n] = clock() - t0
    bc.disconnect()

    print(f"robot {args.robot}: nq={model.nq}, nzeta={model.nzeta}, frames {frames}, "
          f"{args.calls} calls each")
    med = {k: float(np.median(v)) * 1e6 for k, v in times.items()}
    for key, v in times.items():
        print(f"  {key:10s} median {med[key]:8.1f} us   p99 {np.percentile(v, 99) * 1e6:8.1f} us")
    base = med["one_call"]
    print("ratios of medians (x / one_call): "
          + ", ".join(f"{k} {med[k] / base:.2f}" for k in variants if k != "one_call"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
