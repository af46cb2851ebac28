"""
The quickstart job: train and evaluate BDQN on the thesis' Swing-Up Pendulum.

Uses the ``sb3_bdqn/PendulumSwingUp-v0`` block of ``hyperparams/bdqn.yml`` (thesis Table 4.1, 30 iterations of
C = 200). After every iteration the greedy policy is scored as in the thesis (section 4.2): 5 episodes of 200
steps from random states, unscaled rewards summed, averaged over the episodes. Writes a TensorBoard log, the
evaluations, the model and a PNG learning curve to ``--out``.

Run: ``python -m sb3_bdqn.quickstart`` (``--help`` for options).
"""

import argparse
import json
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_bdqn import BDQN
from sb3_bdqn.envs import PENDULUM_SWING_UP_ID
from sb3_bdqn.zoo_config import env_wrapper, load_hyperparams, model_kwargs


def plot_learning_curve(timesteps: np.ndarray, scores: np.ndarray, interval: int, path: Path, title: str) -> None:
    """
    Plot the greedy score after each boosting iteration.

    :param timesteps: Environment steps at each evaluation ``[n_evaluations]``
    :param scores: Episode returns ``[n_evaluations, n_episodes]``
    :param interval: The boosting interval C (to convert steps to iterations)
    :param path: PNG file to write
    :param title: Plot title
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    iterations = timesteps / interval
    mean = scores.mean(axis=1)
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    ax.fill_between(iterations, scores.min(axis=1), scores.max(axis=1), alpha=0.25, label="min-max over episodes")
    ax.plot(iterations, mean, marker="o", markersize=3, label="score (mean of episodes)")
    ax.axhline(-150, color="grey", linestyle="--", linewidth=1, label="thesis BDQN peak (about -150)")
    ax.set_xlabel(f"iteration (C = {interval} steps)")
    ax.set_ylabel("greedy score (unscaled return)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict[str, float | None]:
    """
    :param argv: Command line arguments (``sys.argv[1:]`` when ``None``)
    :return: The summary that is also printed and written to ``summary.json``
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/quickstart"), help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--n-timesteps", type=int, default=None, help="override the number of environment steps")
    parser.add_argument("--n-eval-episodes", type=int, default=5, help="greedy episodes per evaluation (thesis: 5)")
    parser.add_argument("--no-progress-bar", action="store_true", help="do not show the progress bar")
    args = parser.parse_args(argv)

    hyperparams = load_hyperparams("bdqn", PENDULUM_SWING_UP_ID)
    n_timesteps = args.n_timesteps or int(hyperparams["n_timesteps"])
    kwargs = model_kwargs(hyperparams)
    interval = int(kwargs["target_update_interval"])
    args.out.mkdir(parents=True, exist_ok=True)

    # Training env: thesis reward scaling r / 10 (the wrapper sits outside Monitor, which records unscaled returns)
    train_env = make_vec_env(PENDULUM_SWING_UP_ID, n_envs=1, seed=args.seed, wrapper_class=env_wrapper(hyperparams))
    # Evaluation env: unscaled rewards
    eval_env = make_vec_env(PENDULUM_SWING_UP_ID, n_envs=1, seed=args.seed + 10_000)

    model = BDQN(env=train_env, tensorboard_log=str(args.out / "tensorboard"), seed=args.seed, **kwargs)
    eval_callback = EvalCallback(
        eval_env,
        eval_freq=interval,
        n_eval_episodes=args.n_eval_episodes,
        deterministic=True,
        log_path=str(args.out),
        verbose=0,
    )
    model.learn(n_timesteps, callback=eval_callback, progress_bar=not args.no_progress_bar, tb_log_name="BDQN")
    model.save(args.out / "bdqn_pendulum")

    evaluations = np.load(args.out / "evaluations.npz")
    timesteps, scores = evaluations["timesteps"], evaluations["results"]
    plot_path = args.out / "learning_curve.png"
    net_arch = model.policy.net_arch
    plot_learning_curve(timesteps, scores, interval, plot_path, f"BDQN, thesis Pendulum, hidden {net_arch}, seed {args.seed}")

    iterations = timesteps // interval
    late = (iterations >= 20) & (iterations <= 30)
    summary = {
        "n_timesteps": int(model.num_timesteps),
        "n_members": model.n_members,
        "final_score": float(scores[-1].mean()),
        "mean_score_iterations_20_30": float(scores[late].mean()) if late.any() else None,
        "best_score": float(scores.mean(axis=1).max()),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    late_mean = summary["mean_score_iterations_20_30"]
    print(
        f"BDQN on {PENDULUM_SWING_UP_ID}: {summary['n_members']} members after {summary['n_timesteps']} steps; "
        f"greedy score {summary['final_score']:.1f} "
        f"(mean of iterations 20-30: {'n/a' if late_mean is None else f'{late_mean:.1f}'}, best {summary['best_score']:.1f})"
    )
    print(f"Learning curve: {plot_path}\nTensorBoard: tensorboard --logdir {args.out / 'tensorboard'}")
    return summary


if __name__ == "__main__":
    main()
