"""Record a headless video of the StereoSoccer-v0 env: top-down view with the true pose,
the estimate and its 2-sigma ellipse, and the left/right images with detections.

    stereo-soccer video --out video.mp4 --policy rect --steps 300
    stereo-soccer video --out robocup.mp4 --world robocup --steps 100
    stereo-soccer video --out agent.mp4 --policy model:docs/agents/model.zip --steps 300

Works with no display and no variables set (MuJoCo renders through EGL).
"""
from __future__ import annotations

import argparse
import sys

import sim  # noqa: F401  (GL backend choice before mujoco is imported)
import gymnasium as gym

from sim.config import WORLDS
from sim.lighting import LightingRandomization
from sim.policies import GOTO_POLICIES, POLICIES, make_policy
from sim.video import record


def main(argv=None, prog=None):
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output file, .mp4 or .gif")
    ap.add_argument("--steps", type=int, default=300, help="env steps to record (default 300)")
    ap.add_argument("--seed", type=int, default=0, help="env and policy seed (default 0)")
    ap.add_argument("--policy", default="track", metavar="POLICY",
                    help=f"what drives the robot: one of {', '.join(POLICIES + GOTO_POLICIES)}"
                         " or model:PATH (a trained agent, e.g. stereo-soccer train's "
                         "model.zip, in the env it was trained for); default: track = "
                         "wander, head on the nearest landmark; active = wander, head where "
                         "the EKF track gains most; goto* drive through the waypoints task")
    ap.add_argument("--tracking", action="store_true",
                    help="run the EKF tracker and draw its track (implied by --policy active)")
    ap.add_argument("--trial", type=int, default=0,
                    help="which of the paper's trials a trajectory policy follows")
    ap.add_argument("--fps", type=float, default=None, help="frames per second "
                    "(default: the env's control rate)")
    ap.add_argument("--sensor", default="rendered", choices=("rendered", "synthetic"))
    ap.add_argument("--world", default="plain", choices=WORLDS,
                    help="plain, or robocup (moving robots and ball; default: plain)")
    ap.add_argument("--random-lighting", action="store_true",
                    help="draw the hall lights per episode (LightingRandomization defaults)")
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error("--steps must be >= 1")
    if not (args.policy in POLICIES + GOTO_POLICIES or args.policy.startswith("model:")):
        ap.error(f"--policy must be one of {POLICIES + GOTO_POLICIES} or model:PATH, got "
                 f"{args.policy!r}")
    policy = make_policy(args.policy, seed=args.seed, trial=args.trial)
    # a trained agent plays in the env it was trained for; goto* in the waypoints task
    task_kwargs = dict(getattr(policy, "env_kwargs", None) or (
        {"task": "waypoints"} if args.policy in GOTO_POLICIES else {}))
    if task_kwargs.get("tracking", args.tracking) or args.policy == "active":
        task_kwargs["tracking"] = True

    env = gym.make("sim:StereoSoccer-v0", render_mode="rgb_array", sensor=args.sensor,
                   **task_kwargs, world=args.world,
                   lighting_randomization=LightingRandomization() if args.random_lighting
                   else None,
                   max_episode_steps=max(args.steps, 2))
    try:
        path = record(env, policy, args.steps, args.out, fps=args.fps, seed=args.seed,
                      progress=True)
    finally:
        env.close()
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
