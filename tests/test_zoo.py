"""Tests for the RL Zoo integration: the ``sb3-bdqn`` command, registration, hyperparameter files, samplers."""

import csv
import re
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl

import sb3_bdqn
from sb3_bdqn import BDQN, BaselineDQN
from sb3_bdqn.cli import main, train_arguments
from sb3_bdqn.envs import LUNAR_LANDER_ID, MOUNTAIN_CAR_ID, PENDULUM_SWING_UP_ID
from sb3_bdqn.zoo import (
    BOOSTING_CHOICES,
    CONDITIONAL_CHOICES,
    EVAL_ENV_KWARGS,
    ZOO_ALGORITHMS,
    ReplayFreeLoader,
    convert_bdqn_params,
    default_config,
    register_zoo,
    replay_free_loading,
    sample_bdqn_params,
    sample_dqn_baseline_params,
)
from sb3_bdqn.zoo_config import hyperparams_dir, model_kwargs

# Box2D's SWIG bindings warn on import (and crash if that warning is turned into an error)
pytestmark = pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning")

REPO = Path(__file__).resolve().parent.parent
THESIS_IDS = (PENDULUM_SWING_UP_ID, MOUNTAIN_CAR_ID, LUNAR_LANDER_ID)
ZOO_IDS = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "LunarLander-v3")
# A tiny, quickly learning BDQN: one gradient step per environment step, a merge every 100 steps from step 32 on
TINY = (
    "policy_kwargs:dict(net_arch=[8])",
    "train_freq:1",
    "gradient_steps:1",
    "target_update_interval:100",
    "learning_starts:32",
    "batch_size:32",
    "buffer_size:10000",
)


def train(tmp_path: Path, env_id: str, *args: str, params: tuple[str, ...] = TINY, n: int = 300) -> Path:
    """Run ``sb3-bdqn train --algo bdqn`` in-process; return the run folder."""
    argv = ["train", "--algo", "bdqn", "--env", env_id, "-n", str(n), "-f", str(tmp_path / "logs"), "--seed", "0"]
    argv += ["--eval-freq", "-1", *args, "-params", *params]
    assert main(argv) == 0
    return latest_run(tmp_path, "bdqn", env_id)


def latest_run(tmp_path: Path, algo: str, env_id: str) -> Path:
    """The newest run folder of RL Zoo's ``logs/{algo}/{env}_{n}``."""
    runs = (tmp_path / "logs" / algo).glob(env_id.replace("/", "-") + "_*")
    return max((run for run in runs if run.is_dir()), key=lambda run: int(run.name.split("_")[-1]))


def model_path(run: Path, env_id: str) -> Path:
    return run / (env_id.replace("/", "-") + ".zip")


def run_module(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sb3_bdqn", *args], cwd=cwd, capture_output=True, text=True, timeout=120)


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Nothing is written into the repository
    monkeypatch.chdir(tmp_path)


# --- Registration ---


def test_import_sb3_bdqn_does_not_import_rl_zoo3() -> None:
    code = "import sys, sb3_bdqn; assert 'rl_zoo3' not in sys.modules, 'rl_zoo3 imported'"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_namespace_holds_the_api_and_subpackages_only() -> None:
    import pkgutil

    subpackages = {module.name for module in pkgutil.iter_modules(sb3_bdqn.__path__)}
    public = {name for name in vars(sb3_bdqn) if not name.startswith("_")}
    assert public - set(sb3_bdqn.__all__) <= subpackages, public - set(sb3_bdqn.__all__) - subpackages
    assert not hasattr(sb3_bdqn, "importlib")


def test_register_zoo() -> None:
    import rl_zoo3
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER

    register_zoo()
    register_zoo()  # idempotent
    assert rl_zoo3.ALGOS["bdqn"] is BDQN
    assert rl_zoo3.ALGOS["dqn_baseline"] is BaselineDQN
    assert HYPERPARAMS_SAMPLER["dqn_baseline"] is sample_dqn_baseline_params
    assert rl_zoo3.ALGOS["dqn"] is DQN  # SB3's key keeps its meaning
    assert HYPERPARAMS_SAMPLER["bdqn"] is sample_bdqn_params
    assert HYPERPARAMS_CONVERTER["bdqn"] is convert_bdqn_params
    for key in ZOO_ALGORITHMS:
        assert key in rl_zoo3.ALGOS and (hyperparams_dir() / f"{key}.yml").is_file()


def test_register_zoo_refuses_a_taken_key(monkeypatch: pytest.MonkeyPatch) -> None:
    import rl_zoo3

    monkeypatch.setitem(rl_zoo3.ALGOS, "bdqn", DQN)
    with pytest.raises(ValueError, match="already taken"):
        register_zoo()


def test_default_config() -> None:
    ours = hyperparams_dir()
    assert default_config("bdqn", "CartPole-v1") == ours / "bdqn.yml"
    assert default_config("bdqn", "Taxi-v3") == ours / "bdqn.yml"  # RL Zoo then reports the missing block
    assert default_config("dqn_baseline", LUNAR_LANDER_ID) == ours / "dqn_baseline.yml"
    assert default_config("dqn", PENDULUM_SWING_UP_ID) == ours / "dqn.yml"
    assert default_config("dqn", "CartPole-v1") is None  # RL Zoo's own dqn.yml
    assert default_config("ppo", "CartPole-v1") is None


def test_train_arguments() -> None:
    conf = str(hyperparams_dir() / "bdqn.yml")
    assert train_arguments(["--algo", "bdqn", "--env", "CartPole-v1"])[-2:] == ["--conf-file", conf]
    assert train_arguments(["--algo=bdqn"])[-2:] == ["--conf-file", conf]  # RL Zoo's default env, CartPole-v1
    # -conf overrides, in any spelling
    for given in (["-conf", "my.yml"], ["--conf-file", "my.yml"], ["--conf-file=my.yml"]):
        assert train_arguments(["--algo", "bdqn", *given]) == ["--algo", "bdqn", *given]
    assert train_arguments(["--algo", "ppo"]) == ["--algo", "ppo"]
    # Evaluation time limits for the thesis ids without one, keeping --env-kwargs
    args = train_arguments(["--algo", "bdqn", "--env", LUNAR_LANDER_ID, "--env-kwargs", "enable_wind:True"])
    assert args[-3:] == ["--eval-env-kwargs", "enable_wind:True", "max_episode_steps:500"]
    assert EVAL_ENV_KWARGS[MOUNTAIN_CAR_ID] == {"max_episode_steps": 1000}
    given = ["--algo", "bdqn", "--env", MOUNTAIN_CAR_ID, "--eval-env-kwargs", "max_episode_steps:50"]
    assert "--eval-env-kwargs" not in train_arguments(given)[len(given) :]
    # Unparsable arguments are left to RL Zoo's parser
    assert train_arguments(["--algo"]) == ["--algo"]


# --- Hyperparameter files ---

# Table 4.1 and the C values of section 4.2
TABLE_4_1 = {
    PENDULUM_SWING_UP_ID: dict(batch_size=128, buffer_size=100_000, gamma=0.95, learning_rate=0.003, decay=0.0005),
    MOUNTAIN_CAR_ID: dict(batch_size=128, buffer_size=100_000, gamma=0.99, learning_rate=0.001, decay=0.00002),
    LUNAR_LANDER_ID: dict(batch_size=400, buffer_size=100_000, gamma=0.999, learning_rate=0.001, decay=0.00006),
}


def load_blocks(algo: str) -> dict[str, dict[str, Any]]:
    with open(hyperparams_dir() / f"{algo}.yml") as file:
        return yaml.safe_load(file)


@pytest.mark.parametrize("algo", ["bdqn", "dqn", "dqn_baseline"])
@pytest.mark.parametrize("env_id", THESIS_IDS)
def test_thesis_blocks(algo: str, env_id: str) -> None:
    block = load_blocks(algo)[env_id]
    table = TABLE_4_1[env_id]
    for key in ("batch_size", "buffer_size", "gamma", "learning_rate"):
        assert block[key] == table[key], key
    assert block["learning_starts"] == block["batch_size"]  # from one full batch on
    assert block["exploration_initial_eps"] == 1.0 and block["exploration_final_eps"] == 0.01
    # one update per environment step (Algorithm 2); BDQN's Pendulum block takes two gradient steps each, the choice
    # of docs/learning_quality.md, without clipping
    bdqn_pendulum = algo == "bdqn" and env_id == PENDULUM_SWING_UP_ID
    assert block["train_freq"] == 1 and block["gradient_steps"] == (2 if bdqn_pendulum else 1)
    if bdqn_pendulum:
        assert block["max_grad_norm"] is None
    if algo != "dqn":
        assert block["exploration_schedule_type"] == "exponential" and block["exploration_decay"] == table["decay"]
    else:
        # The linear ramp with the exponential's area: 2 / decay steps
        ramp = block["exploration_fraction"] * block["n_timesteps"]
        assert ramp == pytest.approx(2 / table["decay"], rel=1e-3)
    c_lunar_lander = 10_000 if algo == "bdqn" else 600
    assert block["target_update_interval"] == {PENDULUM_SWING_UP_ID: 200, LUNAR_LANDER_ID: c_lunar_lander}.get(
        env_id, block["target_update_interval"]
    )


@pytest.mark.parametrize("algo", ["bdqn", "dqn", "dqn_baseline"])
def test_thesis_values_are_commented(algo: str) -> None:
    # Every value of the thesis blocks says where it comes from
    block = None
    for line in (hyperparams_dir() / f"{algo}.yml").read_text().splitlines():
        if re.match(r"^\S", line):
            block = line.rstrip(":")
        elif block in THESIS_IDS and re.match(r"^ {2}\w+: \S", line):
            assert "#" in line, f"{algo}.yml, {block}: {line.strip()}"


def test_dqn_baseline_has_every_bdqn_block() -> None:
    bdqn, baseline = load_blocks("bdqn"), load_blocks("dqn_baseline")
    assert set(bdqn) <= set(baseline)
    # RL Zoo's usual environments: the same settings where the algorithms share them (BDQN's C is DQN's target
    # update interval; BDQN's own policy options, e.g. residual_init, are not DQN's)
    for env_id in ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "PongNoFrameskip-v4"):
        shared = {key: value for key, value in bdqn[env_id].items() if key != "policy_kwargs"}
        assert {key: baseline[env_id].get(key) for key in shared} == shared, env_id
    net_arch = [model_kwargs(baseline[env_id]).get("policy_kwargs", {}).get("net_arch") for env_id in ZOO_IDS[:3]]
    assert net_arch == [model_kwargs(bdqn[env_id])["policy_kwargs"]["net_arch"] for env_id in ZOO_IDS[:3]]


@pytest.mark.parametrize("algo", ["bdqn", "dqn", "dqn_baseline"])
def test_blocks_build_models(algo: str) -> None:
    algo_class = {"bdqn": BDQN, "dqn": DQN, "dqn_baseline": BaselineDQN}[algo]
    blocks = load_blocks(algo)
    if algo == "bdqn":
        assert set(ZOO_IDS) <= set(blocks)
    for env_id, block in blocks.items():
        if env_id not in gym.registry:
            # Atari blocks need the optional ale-py (the 'atari' extra)
            assert "NoFrameskip" in env_id
            continue
        kwargs = model_kwargs(block)
        kwargs.pop("callback", None)
        kwargs.update(buffer_size=10)
        model = algo_class(env=env_id, **kwargs)
        assert model.target_update_interval == block["target_update_interval"]


# --- Samplers ---


SHARED_PARAMS = {
    "n_hidden",
    "target_update_interval",
    "learning_rate",
    "batch_size_pow",
    "one_minus_gamma",
    "exploration_decay",
    "double_q",
}


def test_baseline_sampler_and_converter() -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(5):
        trial = study.ask()
        hyperparams = sample_dqn_baseline_params(trial, 0, 1, {})
        assert set(trial.params) == SHARED_PARAMS
        assert hyperparams == convert_bdqn_params(trial.params)
        assert hyperparams["policy_kwargs"] == {"net_arch": [trial.params["n_hidden"]]}
        assert hyperparams["learning_starts"] == hyperparams["batch_size"] == 2 ** trial.params["batch_size_pow"]
        assert 0.9 <= hyperparams["gamma"] < 1 and hyperparams["exploration_schedule_type"] == "exponential"
        BDQN("MlpPolicy", "CartPole-v1", buffer_size=10, **hyperparams)
        BaselineDQN("MlpPolicy", "CartPole-v1", buffer_size=10, **hyperparams)
        study.tell(trial, 0.0)


def test_bdqn_sampler_covers_boosting() -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    seen: dict[str, set] = {name: set() for name in BOOSTING_CHOICES}
    for _ in range(60):
        trial = study.ask()
        hyperparams = sample_bdqn_params(trial, 0, 1, {})
        params = trial.params
        window_allowed = params["residual_target"] == "bellman" and params["consolidate_every"] is None
        assert set(params) == SHARED_PARAMS | set(BOOSTING_CHOICES) - (set() if window_allowed else CONDITIONAL_CHOICES)
        params = {"trainable_members": 1, **params}
        assert hyperparams == convert_bdqn_params(trial.params)
        assert hyperparams["policy_kwargs"] == {
            "net_arch": [params["n_hidden"]] * params["n_layers"],
            "residual_init": params["residual_init"],
            "reset_optimizer": params["reset_optimizer"],
            "shrinkage": params["shrinkage"],
            "layer_norm": params["layer_norm"],
        }
        assert hyperparams["train_freq"] == params["train_freq"]
        assert hyperparams["gradient_steps"] == max(1, round(params["train_freq"] * params["gradient_ratio"]))
        assert trial.user_attrs["gradient_steps"] == hyperparams["gradient_steps"]
        assert hyperparams["max_members"] == params["max_members"]
        for name in ("residual_target", "merge_trigger", "merge_fit_threshold", "merge_max_periods"):
            assert hyperparams[name] == params[name]
        assert hyperparams.get("trainable_members", 1) == params["trainable_members"] in (1, 2, 3)
        assert hyperparams["consolidate_every"] == params["consolidate_every"]
        for name in BOOSTING_CHOICES:
            seen[name].add(params[name])
        model = BDQN("MlpPolicy", "CartPole-v1", buffer_size=10, **hyperparams)
        assert model.policy.residual_init == params["residual_init"]
        assert model.policy.shrinkage == params["shrinkage"]
        assert model.policy.layer_norm == params["layer_norm"] == model.q_net_target.ensemble.layer_norm
        assert model.gradient_steps == hyperparams["gradient_steps"]
        assert (model.residual_target, model.merge_trigger) == (params["residual_target"], params["merge_trigger"])
        assert (model.merge_fit_threshold, model.merge_max_periods) == (
            params["merge_fit_threshold"],
            params["merge_max_periods"],
        )
        assert model.trainable_members == params["trainable_members"]
        assert model.consolidate_every == params["consolidate_every"]
        study.tell(trial, 0.0)
    # every choice of every boosting dimension is reached
    assert {name: len(values) for name, values in seen.items()} == {
        name: len(choices) for name, choices in BOOSTING_CHOICES.items()
    }


def test_converter_refuses_ratio_without_train_freq() -> None:
    assert convert_bdqn_params({"train_freq": 4, "gradient_ratio": 0.25})["gradient_steps"] == 1
    assert convert_bdqn_params({"train_freq": 256, "gradient_ratio": 2.0})["gradient_steps"] == 512
    with pytest.raises(ValueError, match="gradient_ratio needs train_freq"):
        convert_bdqn_params({"gradient_ratio": 2.0})


# --- The command ---


def test_command_help_version_and_unknown(capsys: pytest.CaptureFixture) -> None:
    assert main([]) == 2
    assert main(["--help"]) == 0
    assert "train" in capsys.readouterr().out
    assert main(["--version"]) == 0
    assert sb3_bdqn.__version__ in capsys.readouterr().out
    with pytest.raises(SystemExit, match="unknown command"):
        main(["fly"])
    with pytest.raises(SystemExit) as error:
        main(["train", "--help"])
    assert error.value.code == 0
    assert "sb3-bdqn train" in capsys.readouterr().out


@pytest.mark.parametrize("env_id", [*THESIS_IDS, "CartPole-v1"])
def test_train_each_env(tmp_path: Path, env_id: str) -> None:
    run = train(tmp_path, env_id)
    model = BDQN.load(model_path(run, env_id))
    assert model.num_timesteps == 300 and model.n_members == 3  # merges at 100, 200, 300
    config = yaml.load((run / env_id.replace("/", "-") / "args.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert config["conf_file"] == str(hyperparams_dir() / "bdqn.yml")


def test_experiment_verb_points_to_the_repository(capsys: pytest.CaptureFixture[str]) -> None:
    # the experiments run from a clone (python -m research): one line, exit status 2, no traceback
    assert main(["experiment", "--list"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "python -m research" in err and "clone of the repository" in err
    done = subprocess.run([sys.executable, "-m", "sb3_bdqn", "experiment"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr and "python -m research" in done.stderr


def test_train_exit_status_as_a_command(tmp_path: Path) -> None:
    args = ["--env", "CartPole-v1", "-n", "200", "-f", "logs", "--eval-freq", "-1", "-params", *TINY]
    done = run_module("train", "--algo", "bdqn", *args, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "logs" / "bdqn" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()


def test_console_script(tmp_path: Path) -> None:
    script = Path(sys.executable).parent / "sb3-bdqn"
    if not script.is_file():
        pytest.skip("the package is not installed with its console script in this environment")
    done = subprocess.run([str(script), "--version"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.startswith(f"sb3-bdqn {sb3_bdqn.__version__}")


def test_dqn_key_is_sb3_dqn_with_thesis_values(tmp_path: Path) -> None:
    argv = ["train", "--algo", "dqn", "--env", PENDULUM_SWING_UP_ID, "-n", "200", "-f", "logs", "--eval-freq", "-1"]
    assert main([*argv, "-params", "buffer_size:1000"]) == 0
    model = DQN.load(tmp_path / "logs" / "dqn" / "sb3_bdqn-PendulumSwingUp-v0_1" / "sb3_bdqn-PendulumSwingUp-v0.zip")
    assert model.gamma == 0.95 and model.target_update_interval == 200 and model.batch_size == 128


def test_dqn_baseline_key(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    env_id, name = LUNAR_LANDER_ID, "sb3_bdqn-LunarLanderThesis-v0"
    argv = ["--algo", "dqn_baseline", "--env", env_id, "-f", str(tmp_path / "logs"), "--seed", "0"]
    params = ["-params", "policy_kwargs:dict(net_arch=[8])", "learning_starts:32", "batch_size:32", "buffer_size:1000"]
    assert main(["train", *argv, "-n", "300", "--eval-freq", "-1", *params, "double_q:True"]) == 0
    model = BaselineDQN.load(model_path(latest_run(tmp_path, "dqn_baseline", env_id), env_id))
    assert model.double_q and model.target_update_interval == 600 and model.exploration_schedule_type == "exponential"
    assert model.gamma == 0.999 and model.exploration_rate == pytest.approx(0.01 + 0.99 * np.exp(-0.00006 * 300))
    assert main(["enjoy", *argv, "-n", "100", "--no-render"]) == 0
    assert name in capsys.readouterr().out


def test_bad_algo_or_env(tmp_path: Path) -> None:
    done = run_module("train", "--algo", "bdqnn", "--env", "CartPole-v1", cwd=tmp_path)
    assert done.returncode == 2 and "invalid choice: 'bdqnn'" in done.stderr
    assert "bdqn" in done.stderr  # the valid keys are listed
    done = run_module("train", "--algo", "bdqn", "--env", "sb3_bdqn/PendulumSwingUp-v1", cwd=tmp_path)
    assert done.returncode != 0
    assert "sb3_bdqn/PendulumSwingUp-v1 not found in gym registry, you maybe meant sb3_bdqn/PendulumSwingUp-v0" in done.stderr
    with pytest.raises(ValueError, match="Hyperparameters not found for bdqn-Pendulum-v1"):
        main(["train", "--algo", "bdqn", "--env", "Pendulum-v1", "-f", "logs"])


def test_resume_continues_members(tmp_path: Path) -> None:
    first = train(tmp_path, "CartPole-v1")
    assert BDQN.load(model_path(first, "CartPole-v1")).n_members == 3
    second = train(tmp_path, "CartPole-v1", "-i", str(model_path(first, "CartPole-v1")))
    assert second != first
    assert BDQN.load(model_path(second, "CartPole-v1")).n_members == 6


def test_save_replay_buffer_then_resume(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    first = train(tmp_path, "CartPole-v1", "--save-replay-buffer")
    assert load_from_pkl(first / "replay_buffer.pkl").size() == 300
    second = train(tmp_path, "CartPole-v1", "--save-replay-buffer", "-i", str(model_path(first, "CartPole-v1")), n=200)
    assert "Loading replay buffer" in capsys.readouterr().out
    assert load_from_pkl(second / "replay_buffer.pkl").size() == 500  # 300 reloaded + 200 new transitions


def test_checkpoints(tmp_path: Path) -> None:
    run = train(tmp_path, "CartPole-v1", "--save-freq", "100")
    assert {p.name for p in run.glob("rl_model_*.zip")} == {f"rl_model_{n}_steps.zip" for n in (100, 200, 300)}
    # RL Zoo's callbacks run before the algorithm's step hook: the checkpoint at 200 precedes the merge at 200
    assert BDQN.load(run / "rl_model_200_steps.zip").n_members == 1


def test_enjoy_without_full_replay_buffer(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    import rl_zoo3

    train(tmp_path, "CartPole-v1")
    sizes: list[int] = []
    init = ReplayBuffer.__init__

    def recording_init(self: ReplayBuffer, buffer_size: int, *args: Any, **kwargs: Any) -> None:
        sizes.append(buffer_size)
        init(self, buffer_size, *args, **kwargs)

    monkeypatch.setattr(ReplayBuffer, "__init__", recording_init)
    argv = ["enjoy", "--algo", "bdqn", "--env", "CartPole-v1", "-f", str(tmp_path / "logs"), "-n", "300", "--no-render"]
    assert main(argv) == 0
    assert sizes == [1]  # the yml's buffer_size is 10000
    assert "Episode Reward" in capsys.readouterr().out
    assert rl_zoo3.ALGOS["bdqn"] is BDQN  # restored after enjoy


def test_tau_outside_zero_one_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"tau must be a number in \[0, 1\]"):
        train(tmp_path, "CartPole-v1", params=(*TINY, "tau:1.5"))
    run = train(tmp_path, "CartPole-v1", params=(*TINY, "tau:0.5"))
    assert BDQN.load(model_path(run, "CartPole-v1")).tau == 0.5


def test_record_video(tmp_path: Path) -> None:
    import rl_zoo3

    train(tmp_path, "CartPole-v1")
    videos = tmp_path / "videos"
    argv = ["--algo", "bdqn", "--env", "CartPole-v1", "-f", str(tmp_path / "logs"), "-n", "20", "-o", str(videos)]
    assert main(["record-video", *argv]) == 0
    (video,) = videos.glob("*.mp4")
    assert video.stat().st_size > 1000 and "bdqn" in video.name
    assert main(["record_video", *argv]) == 0  # RL Zoo's spelling
    assert rl_zoo3.ALGOS["bdqn"] is BDQN


def test_record_video_without_ffmpeg(monkeypatch: pytest.MonkeyPatch) -> None:
    import imageio_ffmpeg

    def no_ffmpeg() -> str:
        raise RuntimeError("No ffmpeg exe could be found")

    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", no_ffmpeg)
    with pytest.raises(SystemExit, match=r"record-video needs an ffmpeg binary \(No ffmpeg exe"):
        main(["record-video", "--algo", "bdqn"])


def test_replay_free_loader(tmp_path: Path) -> None:
    BDQN("MlpPolicy", "CartPole-v1", buffer_size=5000).save(tmp_path / "model")
    with replay_free_loading():
        import rl_zoo3

        loader = rl_zoo3.ALGOS["bdqn"]
        assert isinstance(loader, ReplayFreeLoader)
        model = loader.load(tmp_path / "model.zip", custom_objects={"learning_rate": 0.0})
    assert type(model) is BDQN and model.replay_buffer is not None and model.replay_buffer.buffer_size == 1


def test_pendulum_reward_scale_is_training_only(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    env_id, name = PENDULUM_SWING_UP_ID, "sb3_bdqn-PendulumSwingUp-v0"
    run = train(tmp_path, env_id, "--eval-freq", "200", "--eval-episodes", "2", n=400)
    # Training returns (Monitor) and RL Zoo's evaluation scores are unscaled: an untrained swing-up costs
    # about -800 to -1,700 per 200 steps, the scaled reward a tenth of it
    with open(run / "0.monitor.csv") as file:
        returns = [float(row["r"]) for row in csv.DictReader(line for line in file if not line.startswith("#"))]
    assert len(returns) == 2 and max(returns) < -400
    assert np.load(run / "evaluations.npz")["results"].max() < -400
    capsys.readouterr()
    # enjoy sums the rewards the agent sees (scaled); its --reward-log Monitor records the unscaled ones
    argv = ["enjoy", "--algo", "bdqn", "--env", env_id, "-f", str(tmp_path / "logs"), "-n", "400", "--no-render"]
    assert main([*argv, "--reward-log", str(tmp_path / "enjoy")]) == 0
    printed = [float(x) for x in re.findall(r"Episode Reward: (-?[\d.]+)", capsys.readouterr().out)]
    with open(tmp_path / "enjoy" / "0.monitor.csv") as file:
        logged = [float(row["r"]) for row in csv.DictReader(line for line in file if not line.startswith("#"))]
    assert len(printed) == len(logged) == 2
    np.testing.assert_allclose(logged, np.array(printed) * 10, rtol=1e-3, atol=0.1)
    assert name in str(run)


def test_mountain_car_evaluation_ends(tmp_path: Path) -> None:
    # No time limit in training; the evaluation episodes are cut at 1000 steps, so evaluating cannot hang
    run = train(tmp_path, MOUNTAIN_CAR_ID, "--eval-freq", "100", "--eval-episodes", "1", n=100)
    lengths = np.load(run / "evaluations.npz")["ep_lengths"]
    assert lengths.shape == (1, 1) and lengths.max() <= 1000


def test_tensorboard_scalars(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train(tmp_path, "CartPole-v1", "-tb", str(tmp_path / "tb"), "--eval-freq", "500", "--eval-episodes", "1", n=1000)
    (events,) = (tmp_path / "tb" / "CartPole-v1").glob("BDQN_1/events.out.tfevents.*")
    accumulator = EventAccumulator(str(events))
    accumulator.Reload()
    tags = set(accumulator.Tags()["scalars"])
    boosting = {"train/n_members", "train/bellman_residual", "train/loss", "train/q_value", "train/merge_time_ms"}
    zoo = {"rollout/ep_rew_mean", "rollout/ep_len_mean", "rollout/exploration_rate", "eval/mean_reward"}
    assert boosting | zoo <= tags, sorted(tags)
    members = [event.value for event in accumulator.Scalars("train/n_members")]
    assert members == sorted(members) and members[-1] >= 9  # the merge at step 1,000 follows the last dump


def test_optimize_needs_pandas(monkeypatch: pytest.MonkeyPatch) -> None:
    import sb3_bdqn.extras

    monkeypatch.setattr(sb3_bdqn.extras, "is_installed", lambda name: name != "pandas")
    with pytest.raises(
        SystemExit, match=re.escape("needs the 'plots' extra (no module 'pandas'): pip install 'sb3-bdqn[plots]'")
    ):
        main(["train", "--algo", "bdqn", "-optimize"])


@pytest.mark.parametrize(
    "argv, extra, module",
    [
        (["plot_train", "-a", "bdqn", "-e", "CartPole-v1", "-f", "logs"], "plots", "seaborn"),
        (["all_plots", "-a", "bdqn", "-e", "CartPole-v1", "-f", "logs"], "plots", "seaborn"),
    ],
)
def test_a_missing_extra_is_one_line(monkeypatch: pytest.MonkeyPatch, argv: list[str], extra: str, module: str) -> None:
    import sb3_bdqn.extras

    monkeypatch.setattr(sb3_bdqn.extras, "is_installed", lambda name: name != module)
    with pytest.raises(SystemExit) as error:
        main(argv)
    message = str(error.value)
    assert "\n" not in message and message.endswith(f"pip install 'sb3-bdqn[{extra}]'") and repr(module) in message


def test_require_extra() -> None:
    from sb3_bdqn.extras import EXTRAS, MissingExtraError, missing_modules, require_extra

    require_extra("research", "the research")  # the tests' install has it
    assert missing_modules("box2d") == []
    with pytest.raises(MissingExtraError, match=r"^The feature needs the 'atari' extra \(no module 'no_such_module'\)"):
        require_extra("atari", "The feature", ("no_such_module",))
    assert issubclass(MissingExtraError, ImportError)
    with pytest.raises(ValueError, match="extra must be one of"):
        missing_modules("gpu")
    # Every extra named here is one of pyproject.toml's
    import tomllib

    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert set(EXTRAS) <= set(extras)


def test_optimize_with_shared_sqlite_storage(tmp_path: Path) -> None:
    pytest.importorskip("pandas", reason="RL Zoo's -optimize report needs pandas")
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    argv = ["train", "--algo", "bdqn", "--env", "CartPole-v1", "-n", "300", "-f", str(tmp_path / "logs"), "-optimize"]
    argv += ["--storage", storage, "--study-name", "bdqn-cartpole", "--n-evaluations", "1", "--eval-episodes", "1"]
    argv += ["--no-optim-plots", "--seed", "0"]
    # Two workers on one study: a run of 2 parallel trials, then another run that adds a trial
    assert main([*argv, "--n-trials", "2", "--n-jobs", "2", "--sampler", "random", "--pruner", "median"]) == 0
    assert main([*argv, "--n-trials", "1", "--sampler", "tpe", "--pruner", "halving"]) == 0
    study = optuna.load_study(study_name="bdqn-cartpole", storage=storage)
    assert len(study.trials) == 3
    for trial in study.trials:
        assert trial.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
        assert {"n_hidden", "target_update_interval", "double_q", "exploration_decay"} <= set(trial.params)
    assert len(list((tmp_path / "logs" / "bdqn").glob("report_CartPole-v1_*.csv"))) == 2
    # Train with a trial's hyperparameters (RL Zoo's converter)
    argv = ["train", "--algo", "bdqn", "--env", "CartPole-v1", "-n", "100", "-f", str(tmp_path / "logs")]
    assert main([*argv, "--eval-freq", "-1", "--storage", storage, "--study-name", "bdqn-cartpole", "--trial-id", "1"]) == 0
    model = BDQN.load(model_path(latest_run(tmp_path, "bdqn", "CartPole-v1"), "CartPole-v1"))
    params = study.trials[1].params
    assert model.target_update_interval == params["target_update_interval"]
    assert model.double_q == params["double_q"] and model.policy.net_arch == [params["n_hidden"]] * params["n_layers"]
    assert model.policy.residual_init == params["residual_init"] and model.max_members == params["max_members"]
    assert model.gradient_steps == max(1, round(params["train_freq"] * params["gradient_ratio"]))


@pytest.mark.slow
def test_wheel_ships_the_hyperparams(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(REPO)]
    subprocess.run(cmd, check=True, timeout=300, cwd=tmp_path)
    (wheel,) = tmp_path.glob("sb3_bdqn-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for path in hyperparams_dir().glob("*.yml"):
        assert f"sb3_bdqn/hyperparams/{path.name}" in names
    assert "sb3_bdqn/cli.py" in names and "sb3_bdqn/__main__.py" in names
    assert any(name.endswith("entry_points.txt") for name in names)
