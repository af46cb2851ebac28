"""
The ``sb3-bdqn`` command (also ``python -m sb3_bdqn``): RL Zoo's command line with this package's algorithms
registered (:func:`sb3_bdqn.zoo.register_zoo`) and the thesis environments known.

::

    sb3-bdqn train --algo bdqn --env sb3_bdqn/PendulumSwingUp-v0 -tb runs/tb --eval-freq 200
    sb3-bdqn enjoy --algo bdqn --env sb3_bdqn/PendulumSwingUp-v0 -f logs --no-render -n 1000

Every sub-command and flag is RL Zoo's (``sb3-bdqn train --help``). What this command adds to ``train``, only where
the flag is not given:

- ``--conf-file hyperparams/{algo}.yml`` for this package's keys (and for ``dqn`` on the env ids that
  ``hyperparams/dqn.yml`` has), see :func:`sb3_bdqn.zoo.default_config`;
- ``--eval-env-kwargs max_episode_steps:N`` for Lunar Lander (500, the thesis' evaluation) and Mountain Car
  (1000, so a greedy evaluation ends), see :data:`sb3_bdqn.zoo.EVAL_ENV_KWARGS`.

With ``--save-freq N --save-replay-buffer`` every checkpoint saves the replay buffer too, and
``-i .../rl_model_{n}_steps.zip`` resumes with that checkpoint's buffer (see :func:`sb3_bdqn.zoo.resumable_checkpoints`);
``-i`` may also name the run folder (its newest checkpoint saved with its buffer), and a checkpoint whose buffer file is
missing resumes, with a warning naming it, from the newest one that has both (:func:`sb3_bdqn.zoo.resolve_trained_agent`).

``enjoy`` loads this package's off-policy algorithms without a full-size replay buffer, as RL Zoo does for its own.

``sb3-bdqn experiment NAME`` is this package's own: it reproduces a figure of the thesis
(:mod:`sb3_bdqn.experiments.cli`).
"""

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from typing import Any, NoReturn

PROG = "sb3-bdqn"

USAGE = f"""usage: {PROG} COMMAND [ARGS ...]

RL Zoo's command line with Boosted DQN registered (--algo bdqn).

commands (RL Zoo's; '{PROG} COMMAND --help' lists the flags):
  train           train an agent, or search hyperparameters with -optimize
  enjoy           run a trained agent
  plot_train      plot training curves
  plot_from_file  plot results saved by all_plots
  all_plots       compare the evaluations of several runs

this package's:
  experiment      reproduce a thesis figure: '{PROG} experiment NAME [--profile smoke|full] [--seeds N]
                  [--jobs N] [--out DIR] [--backend local|ray [--address ADDR]]' ('--list' names them)

options:
  -h, --help      show this message and exit
  --version       show the versions of sb3-bdqn and RL Zoo and exit
"""


class _PeekError(Exception):
    """The arguments do not parse; RL Zoo's own parser reports the problem."""


class _PeekParser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _PeekError(message)


def _peek_parser() -> argparse.ArgumentParser:
    # The few flags of RL Zoo's train parser (same spellings, same defaults) that decide what to add
    parser = _PeekParser(add_help=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-conf", "--conf-file", default=None)
    parser.add_argument("--env-kwargs", nargs="+", default=None)
    parser.add_argument("--eval-env-kwargs", nargs="+", default=None)
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    parser.add_argument("-i", "--trained-agent", default="")
    return parser


def _peek(args: Sequence[str]) -> argparse.Namespace | None:
    """:return: The flags of :func:`_peek_parser` in ``args``, or ``None`` where RL Zoo's parser will complain"""
    try:
        return _peek_parser().parse_known_args(list(args))[0]
    except _PeekError:
        return None


def _has_module(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


def _check_train(args: Sequence[str]) -> None:
    """Fail before training what RL Zoo would only fail at the end of a search."""
    known = _peek(args)
    if known is not None and known.optimize_hyperparameters and not _has_module("pandas"):
        raise SystemExit(f"{PROG} train -optimize: RL Zoo writes the study's report with pandas: pip install pandas")


def _as_store_dict(kwargs: dict[str, Any]) -> list[str]:
    # RL Zoo's StoreDict evaluates each value after the first colon
    return [f"{key}:{value!r}" for key, value in kwargs.items()]


def _replace_value(args: list[str], flags: tuple[str, ...], value: str) -> list[str]:
    """``args`` with the value of the (last) given flag replaced (``-i VALUE`` or ``--trained-agent=VALUE``)."""
    args = list(args)
    for index in range(len(args) - 1, -1, -1):
        if args[index] in flags and index + 1 < len(args):
            args[index + 1] = value
            break
        if any(args[index].startswith(f"{flag}=") for flag in flags if flag.startswith("--")):
            args[index] = f"{args[index].split('=', 1)[0]}={value}"
            break
    return args


def train_arguments(args: Sequence[str]) -> list[str]:
    """
    The arguments ``sb3-bdqn train`` hands to RL Zoo's ``train``: ``args`` followed by the defaults described in
    this module's docstring, each only where the user did not give that flag.

    :param args: Command line arguments after ``train``
    :return: The arguments for RL Zoo
    """
    from sb3_bdqn.zoo import EVAL_ENV_KWARGS, default_config, resolve_trained_agent

    args = list(args)
    known = _peek(args)
    if known is None:
        return args
    if known.trained_agent:
        # a run folder, or a checkpoint whose replay buffer is missing: the newest complete checkpoint
        args = _replace_value(args, ("-i", "--trained-agent"), str(resolve_trained_agent(known.trained_agent)))
    added: list[str] = []
    if known.conf_file is None:
        config = default_config(known.algo, known.env)
        if config is not None:
            added += ["--conf-file", str(config)]
    if known.eval_env_kwargs is None and known.env in EVAL_ENV_KWARGS:
        # Without --eval-env-kwargs RL Zoo evaluates with --env-kwargs: keep those
        added += ["--eval-env-kwargs", *(known.env_kwargs or []), *_as_store_dict(EVAL_ENV_KWARGS[known.env])]
    return args + added


#: RL Zoo's sub-commands (those of ``rl_zoo3.cli``) as ``"module:function"``, imported when used: the plot
#: commands need RL Zoo's ``plots`` extra (seaborn, ...), training and enjoying do not.
COMMANDS: dict[str, str] = {
    "train": "rl_zoo3.train:train",
    "enjoy": "rl_zoo3.enjoy:enjoy",
    "plot_train": "rl_zoo3.plots:plot_train",
    "plot_from_file": "rl_zoo3.plots:plot_from_file",
    "all_plots": "rl_zoo3.plots:all_plots",
}


def _zoo_command(command: str) -> Callable[[], None]:
    if command not in COMMANDS:
        raise SystemExit(f"{PROG}: unknown command {command!r}, use one of {', '.join(COMMANDS)} (or --help)")
    module_name, _, function_name = COMMANDS[command].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise SystemExit(
            f"{PROG} {command}: {error}. The plot commands need RL Zoo's plots extra: pip install 'rl_zoo3[plots]'"
        ) from error
    return getattr(module, function_name)


def main(argv: Sequence[str] | None = None) -> int:
    """
    Run an RL Zoo command with this package's algorithms.

    :param argv: Command line arguments without the program name (``sys.argv[1:]`` when ``None``),
        e.g. ``["train", "--algo", "bdqn", "--env", "CartPole-v1"]``
    :return: The exit status (RL Zoo's errors propagate as exceptions, argparse errors as ``SystemExit``)
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, end="")
        return 0 if argv else 2
    if argv[0] == "--version":
        from importlib.metadata import version

        from sb3_bdqn.version import __version__

        print(f"sb3-bdqn {__version__} (rl_zoo3 {version('rl_zoo3')})")
        return 0

    command, args = argv[0], argv[1:]
    if command == "experiment":
        from sb3_bdqn.experiments.cli import main as experiment_main

        return experiment_main(args)

    from sb3_bdqn.zoo import register_zoo, replay_free_loading, resumable_checkpoints

    run = _zoo_command(command)
    register_zoo()
    if command == "train":
        _check_train(args)
        args = train_arguments(args)
    saved_argv = sys.argv
    # RL Zoo's scripts parse sys.argv; "sb3-bdqn train" is the program name in their help and errors
    sys.argv = [f"{PROG} {command}", *args]
    try:
        context = {"enjoy": replay_free_loading, "train": resumable_checkpoints}.get(command, nullcontext)
        with context():
            run()
    finally:
        sys.argv = saved_argv
    return 0


if __name__ == "__main__":
    sys.exit(main())
