"""Train a PPO agent (stable-baselines3, extra ``.[agents]``) for the waypoints task on the
fast synthetic sensor, then evaluate it and every baseline on held-out seeds on the synthetic
and the rendered env (default camera, plain world), episodes paired by start state.

    stereo-soccer train --out runs/agent                      # train + evaluate
    stereo-soccer train --out runs/agent --model runs/agent/model.zip   # evaluate only
    stereo-soccer train --out /tmp/a --timesteps 4096 --eval-episodes 2 --envs synthetic

Writes ``DIR/model.zip`` (the env keywords it needs are saved in it), ``DIR/train.json``
(wall time, timesteps, learning curve), ``DIR/learning_curve.png`` and ``DIR/eval.json``:
``{"command", "train_wall_s", "timesteps", "results": {policy: {env: {"episodes",
"return_mean", "return_sem", "waypoints_mean", "position_error_median", ...}}},
"paired": {env: {baseline: {"mean", "se", "z", "episodes"}}}, "transfer_gap", ...}``.
Held-out episode ``k`` starts from ``env.reset(seed=eval_seed + k)`` for every policy and
both sensors (training envs are seeded ``seed .. seed + num_envs - 1`` and run on).
``--env KEY=VALUE`` passes an env keyword to training and evaluation envs alike. The
synthetic sensor's noise model is always named: ``synthetic_noise="camera"`` unless
``--env synthetic_noise=paper``, so the saved model's env keywords and ``eval.json`` say
which sensor it trained on (a model saved without the keyword is evaluated on ``"camera"``).
"""
from __future__ import annotations

import argparse
import ast
import json
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

#: policies evaluated beside the learned one (``sim.policies.make_policy`` names)
BASELINES = ("goto", "goto_active", "zero", "random")
#: evaluated on the synthetic env only, as references (not baselines): the upper bound
REFERENCES = ("goto_true",)
LEARNED = "ppo"
ENVS = ("synthetic", "rendered")
TASK_KWARGS = {"obs_mode": "agent", "task": "waypoints", "synthetic_noise": "camera"}


def _parse_env_kw(text: str):
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--env takes KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    try:
        value = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        pass  # a plain string
    return key.strip(), value


def build_parser(prog=None) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--timesteps", type=int, default=400_000,
                    help="PPO environment steps (default 400000)")
    ap.add_argument("--num-envs", type=int, default=16, help="training envs (default 16)")
    ap.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    ap.add_argument("--model", default=None,
                    help="evaluate this saved model instead of training (train.json beside "
                         "it, if any, gives train_wall_s and the learning curve)")
    ap.add_argument("--eval-episodes", type=int, default=20,
                    help="held-out episodes per policy and env (default 20)")
    ap.add_argument("--eval-seed", type=int, default=10_000,
                    help="first held-out seed (default 10000)")
    ap.add_argument("--envs", default=",".join(ENVS),
                    help="envs to evaluate on, comma-separated (default synthetic,rendered)")
    ap.add_argument("--baselines", default=",".join(BASELINES),
                    help=f"baseline policies (default {','.join(BASELINES)})")
    ap.add_argument("--workers", type=int, default=1,
                    help="evaluation processes (spawned; default 1)")
    ap.add_argument("--env", type=_parse_env_kw, action="append", default=[],
                    metavar="KEY=VALUE", help="an env keyword for every env (repeatable)")
    ap.add_argument("--n-steps", type=int, default=256, help="PPO rollout steps per env")
    ap.add_argument("--batch-size", type=int, default=512, help="PPO minibatch")
    ap.add_argument("--learning-rate", type=float, default=3e-4)
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap


# ------------------------------------------------------------------------------ training
def train(out: Path, env_kwargs: dict, *, timesteps: int, num_envs: int, seed: int,
          n_steps: int, batch_size: int, learning_rate: float, progress: bool) -> dict:
    """PPO through :class:`sim.agents.SB3VecEnv` on the synthetic sensor; saves
    ``out/model.zip`` and returns ``{"train_wall_s", "timesteps", "curve", "ppo"}``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from sim.agents import ENV_KWARGS_ATTR, make_sb3_vec_env

    torch.set_num_threads(1)

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.points, self.bar = [], None

        def _on_training_start(self):
            if progress:
                from tqdm import tqdm
                self.bar = tqdm(total=timesteps, desc="training", unit="step")

        def _on_step(self):
            for info in self.locals["infos"]:
                ep = info.get("episode")
                if ep is not None:
                    self.points.append((int(self.num_timesteps), float(ep["r"])))
            if self.bar is not None:
                self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self):
            if self.bar is not None:
                self.bar.close()

    hyper = {"n_steps": n_steps, "batch_size": batch_size, "learning_rate": learning_rate,
             "n_epochs": 10, "gamma": 0.99, "gae_lambda": 0.95, "clip_range": 0.2,
             "ent_coef": 0.0, "policy_kwargs": {"net_arch": [64, 64]}}
    venv = make_sb3_vec_env(num_envs, seed=seed, sensor="synthetic", **env_kwargs)
    venv = VecNormalize(VecMonitor(venv), norm_obs=False, norm_reward=True, gamma=0.99)
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **hyper)
    curve = Curve()
    t0 = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=curve)
    wall = time.perf_counter() - t0
    setattr(model, ENV_KWARGS_ATTR, dict(env_kwargs))
    model.save(out / "model.zip")
    venv.close()
    return {"train_wall_s": wall, "timesteps": int(model.num_timesteps), "curve": curve.points,
            "ppo": {**hyper, "num_envs": num_envs, "seed": seed,
                    "vec_env": "SB3VecEnv + VecMonitor + VecNormalize(reward)"}}


# ---------------------------------------------------------------------------- evaluation
def _eval_job(policy_name: str, model_path: str, env_kwargs: dict, seeds: list[int]):
    """Episodes of one policy on one env (a worker process runs this)."""
    import torch

    import sim  # noqa: F401  (GL backend before mujoco)
    from sim.agents import ModelPolicy, run_episode
    from sim.env import StereoSoccerEnv
    from sim.policies import make_policy

    torch.set_num_threads(1)
    policy = (ModelPolicy(model_path) if policy_name == LEARNED
              else make_policy(policy_name, seed=0))
    env = StereoSoccerEnv(**env_kwargs)
    try:
        out = []
        for s in seeds:
            ep = run_episode(env, policy, s)
            ep["seed"] = int(s)
            out.append(ep)
        return out
    finally:
        env.close()


def evaluate(model_path: Path, env_kwargs: dict, *, policies, envs, references, seeds,
             workers: int, progress: bool) -> dict:
    """``{policy: {env: [episode dicts]}}`` for every (policy, env) pair, plus the
    references on the synthetic env."""
    jobs = [(p, e) for e in envs for p in policies]
    jobs += [(p, "synthetic") for p in references if "synthetic" in envs and p not in policies]
    chunks = max(1, workers)
    split = [list(c) for c in np.array_split(np.asarray(seeds), chunks) if len(c)]
    tasks = [(p, e, c) for p, e in jobs for c in split]
    results: dict = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(tasks), desc="evaluating", unit="job")

    def kwargs_for(env):
        return {**env_kwargs, "sensor": env}

    def collect(p, e, eps):
        results.setdefault(p, {}).setdefault(e, []).extend(eps)
        if bar is not None:
            bar.update(1)

    if workers <= 1:
        for p, e, c in tasks:
            collect(p, e, _eval_job(p, str(model_path), kwargs_for(e), [int(s) for s in c]))
    else:
        os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe: one thread per process
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            futures = [(p, e, pool.submit(_eval_job, p, str(model_path), kwargs_for(e),
                                          [int(s) for s in c])) for p, e, c in tasks]
            for p, e, f in futures:
                collect(p, e, f.result())
    if bar is not None:
        bar.close()
    for p in results:  # keep the seed order whatever the workers did
        for e in results[p]:
            results[p][e].sort(key=lambda ep: ep["seed"])
    return results


def learning_curve_figure(path: Path, curve, references: dict) -> None:
    """Episode returns during training (a running mean of 64 episodes) with the baselines'
    synthetic evaluation means as horizontal lines."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    if curve:
        t, r = np.array(curve, dtype=float).T
        k = min(64, len(r))
        smooth = np.convolve(r, np.ones(k) / k, mode="valid")
        ax.plot(t, r, ".", color="0.8", ms=2, label="training episodes")
        ax.plot(t[k - 1:], smooth, color="C0", label=f"PPO (mean of {k} episodes)")
    for i, (name, value) in enumerate(references.items()):
        ax.axhline(value, color=f"C{i + 1}", ls="--", lw=1, label=f"{name} (held-out)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title("PPO on the synthetic sensor, waypoints task")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None, prog=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser(prog)
    args = ap.parse_args(argv)
    envs = [e for e in args.envs.split(",") if e]
    bad = [e for e in envs if e not in ENVS]
    if bad or not envs:
        ap.error(f"--envs takes some of {ENVS}, got {args.envs!r}")
    baselines = [b for b in args.baselines.split(",") if b]
    for name, v in (("--eval-episodes", args.eval_episodes), ("--num-envs", args.num_envs),
                    ("--timesteps", args.timesteps), ("--workers", args.workers)):
        if v < 1:
            ap.error(f"{name} must be >= 1")
    if args.eval_episodes < 2:
        ap.error("--eval-episodes must be >= 2 (standard errors)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env_kwargs = {**TASK_KWARGS, **dict(args.env)}
    env_kwargs.pop("sensor", None)  # training is synthetic; evaluation picks each sensor
    progress = not args.quiet

    if args.model is None:
        meta = train(out, env_kwargs, timesteps=args.timesteps, num_envs=args.num_envs,
                     seed=args.seed, n_steps=args.n_steps, batch_size=args.batch_size,
                     learning_rate=args.learning_rate, progress=progress)
        model_path = out / "model.zip"
        meta["command"] = f"{prog or 'stereo-soccer train'} {shlex.join(argv)}".strip()
        (out / "train.json").write_text(json.dumps(meta, indent=1) + "\n")
    else:
        model_path = Path(args.model)
        if not model_path.is_file():
            ap.error(f"--model {model_path} does not exist")
        side = model_path.parent / "train.json"
        meta = (json.loads(side.read_text()) if side.is_file()
                else {"train_wall_s": None, "timesteps": None, "curve": [], "ppo": None})
        from sim.agents import ModelPolicy
        env_kwargs = {"synthetic_noise": TASK_KWARGS["synthetic_noise"],
                      **ModelPolicy(model_path).env_kwargs, **dict(args.env)}
        env_kwargs.pop("sensor", None)
        if model_path.resolve() != (out / "model.zip").resolve():
            (out / "model.zip").write_bytes(model_path.read_bytes())

    seeds = [args.eval_seed + k for k in range(args.eval_episodes)]
    t0 = time.perf_counter()
    episodes = evaluate(model_path, env_kwargs, policies=[LEARNED] + baselines, envs=envs,
                        references=REFERENCES, seeds=seeds, workers=args.workers,
                        progress=progress)
    eval_wall = time.perf_counter() - t0

    from sim.agents import paired_difference, summarize
    results = {p: {e: summarize(episodes[p][e]) for e in envs}
               for p in [LEARNED] + baselines}
    references = {p: {"synthetic": summarize(episodes[p]["synthetic"])}
                  for p in REFERENCES if p in episodes and p not in results}
    paired = {e: {b: paired_difference(results[LEARNED][e]["returns"], results[b][e]["returns"])
                  for b in baselines} for e in envs}
    gap = None
    if set(ENVS) <= set(envs):
        r_syn = results[LEARNED]["synthetic"]["return_mean"]
        r_ren = results[LEARNED]["rendered"]["return_mean"]
        gap = {p: abs(results[p]["synthetic"]["return_mean"]
                      - results[p]["rendered"]["return_mean"])
               / abs(results[p]["rendered"]["return_mean"])
               if results[p]["rendered"]["return_mean"] else None
               for p in [LEARNED] + baselines}
        gap["learned"] = abs(r_syn - r_ren) / abs(r_ren) if r_ren else None
    report = {"command": f"{prog or 'stereo-soccer train'} {shlex.join(argv)}".strip(),
              "train_command": meta.get("command"),
              "train_wall_s": meta["train_wall_s"], "timesteps": meta["timesteps"],
              "results": results, "learned": LEARNED, "paired": paired,
              "transfer_gap": gap, "references": references,
              "env_kwargs": env_kwargs, "eval_seeds": seeds, "eval_wall_s": eval_wall,
              "ppo": meta.get("ppo")}
    (out / "eval.json").write_text(json.dumps(report, indent=1) + "\n")
    if "synthetic" in envs:
        lines = {p: results[p]["synthetic"]["return_mean"] for p in ("goto", "goto_active")
                 if p in results}
        lines.update({p: references[p]["synthetic"]["return_mean"] for p in references})
        learning_curve_figure(out / "learning_curve.png", meta.get("curve") or [], lines)

    for e in envs:
        print(f"{e}:")
        for p in [LEARNED] + baselines:
            r = results[p][e]
            extra = ""
            if p != LEARNED:
                d = paired[e][p]
                extra = f"   {LEARNED} - {p}: {d['mean']:+.2f} +- {d['se']:.2f} (z {d['z']:.1f})"
            print(f"  {p:12s} return {r['return_mean']:7.2f} +- {r['return_sem']:5.2f}  "
                  f"waypoints {r['waypoints_mean']:5.2f}  error {r['position_error_median']:.3f}"
                  f" m{extra}")
    if gap is not None:
        print(f"transfer gap ({LEARNED}): {gap['learned']:.3f}")
    print(out / "eval.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
