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

``enjoy`` and ``record-video`` (RL Zoo's ``record_video`` script, also spelled ``record_video``) load this package's
off-policy algorithms without a full-size replay buffer, as RL Zoo does for its own. ``record-video`` writes an MP4
with moviepy and the ffmpeg binary of imageio-ffmpeg (both come with RL Zoo) and says so where one is missing. The plot
commands need the ``plots`` extra (:mod:`sb3_bdqn.extras`).

The experiments that reproduce the thesis' figures are not part of the package: they run from a clone of the
repository with ``python -m research`` (``sb3-bdqn experiment`` says so and exits with status 2).
"""

import argparse
import importlib
import importlib.util
import runpy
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
  record-video    record a video of a trained agent (also record_video)
  plot_train      plot training curves
  plot_from_file  plot results saved by all_plots
  all_plots       compare the evaluations of several runs
                  (the plot commands need the plots extra: pip install 'sb3-bdqn[plots]')

the experiments that reproduce the thesis' figures run from a clone of the repository: 'python -m research --list'

options:
  -h, --help      show this message and exit
  --version       show the versions of sb3-bdqn and RL Zoo and exit
"""


#: What ``sb3-bdqn experiment`` says (exit status 2): the experiments left the package for the repository
RESEARCH_MOVED = (
    f"{PROG}: the experiments are not part of the installed package: they run from a clone of the repository with "
    "'python -m research' (e.g. 'python -m research --list')"
)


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
    if known is not None and known.optimize_hyperparameters:
        # RL Zoo writes the study's report with pandas
        _require_extra("plots", f"{PROG} train -optimize", ("pandas",))


def _require_extra(extra: str, feature: str, modules: tuple[str, ...] | None = None) -> None:
    from sb3_bdqn.extras import MissingExtraError, require_extra

    try:
        require_extra(extra, feature, modules)
    except MissingExtraError as error:
        raise SystemExit(str(error)) from None


def _check_video() -> None:
    """``record-video`` writes the video with moviepy and imageio-ffmpeg's ffmpeg binary: fail before loading."""
    if not (_has_module("moviepy") and _has_module("imageio_ffmpeg")):
        raise SystemExit(
            f"{PROG} record-video writes MP4 files with moviepy and imageio-ffmpeg: pip install moviepy imageio-ffmpeg"
        )
    import imageio_ffmpeg

    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as error:
        raise SystemExit(f"{PROG} record-video needs an ffmpeg binary ({error}): pip install imageio-ffmpeg") from None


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


#: RL Zoo's sub-commands (those of ``rl_zoo3.cli``) as ``"module:function"``, imported when used, and its
#: ``record_video`` script as ``"module"`` (run as ``__main__``): the plot commands need the ``plots`` extra
#: (seaborn, ...), the others come with the plain install.
COMMANDS: dict[str, str] = {
    "train": "rl_zoo3.train:train",
    "enjoy": "rl_zoo3.enjoy:enjoy",
    "record-video": "rl_zoo3.record_video",
    "plot_train": "rl_zoo3.plots:plot_train",
    "plot_from_file": "rl_zoo3.plots:plot_from_file",
    "all_plots": "rl_zoo3.plots:all_plots",
}
#: Other spellings of the commands (RL Zoo's module name)
ALIASES: dict[str, str] = {"record_video": "record-video"}
_PLOT_COMMANDS = ("plot_train", "plot_from_file", "all_plots")


def _script(module_name: str) -> Callable[[], None]:
    def run() -> None:
        # As `python -m module` runs it (with the sys.argv that main sets), once ALGOS holds this package's keys
        runpy.run_module(module_name, run_name="__main__")

    return run


def _zoo_command(command: str) -> Callable[[], None]:
    if command not in COMMANDS:
        raise SystemExit(f"{PROG}: unknown command {command!r}, use one of {', '.join(COMMANDS)} (or --help)")
    if command in _PLOT_COMMANDS:
        _require_extra("plots", f"{PROG} {command}")
    module_name, _, function_name = COMMANDS[command].partition(":")
    if not function_name:
        return _script(module_name)
    return getattr(importlib.import_module(module_name), function_name)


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

    command, args = ALIASES.get(argv[0], argv[0]), argv[1:]
    if command == "experiment":
        print(RESEARCH_MOVED, file=sys.stderr)
        return 2

    from sb3_bdqn.zoo import register_zoo, replay_free_loading, resumable_checkpoints

    run = _zoo_command(command)
    register_zoo()
    if command == "train":
        _check_train(args)
        args = train_arguments(args)
    if command == "record-video":
        _check_video()
    saved_argv = sys.argv
    # RL Zoo's scripts parse sys.argv; "sb3-bdqn train" is the program name in their help and errors
    sys.argv = [f"{PROG} {command}", *args]
    try:
        context = {"enjoy": replay_free_loading, "record-video": replay_free_loading, "train": resumable_checkpoints}.get(
            command, nullcontext
        )
        with context():
            run()
    finally:
        sys.argv = saved_argv
    return 0


if __name__ == "__main__":
    sys.exit(main())
