"""
Reliability: crash-safe checkpoints (SIGKILL and resume, with subprocesses), atomic saves, non-finite values, the
member cap and the memory warning, hostile inputs (other algorithms, corrupted files, other spaces, changing
environments, out-of-range actions) and determinism. docs/reliability.md lists what each test shows.
"""

import functools
import io
import json
import math
import os
import pickle
import random
import re
import signal
import subprocess
import sys
import textwrap
import time
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from sb3_bdqn import BDQN, FusedEnsemble, PrioritizedReplayBuffer
from sb3_bdqn.bdqn import EnsembleMemoryWarning, NonFiniteError
from sb3_bdqn.bdqn.options import NoMergeWarning

REPO = Path(__file__).resolve().parent.parent
#: This file's networks: one hidden layer of 8
POLICY_KWARGS: dict[str, Any] = dict(net_arch=[8])
EXPONENTIAL = dict(exploration_schedule_type="exponential", exploration_decay=1e-3, exploration_final_eps=0.05)


@pytest.fixture(scope="module")
def make_model(make_bdqn: Callable[..., BDQN]) -> Callable[..., BDQN]:
    """This file's models: the small settings (merges every 100 steps from step 100 on) with ``POLICY_KWARGS``."""
    return functools.partial(make_bdqn, policy_kwargs=POLICY_KWARGS)


def expected_members(num_timesteps: int, interval: int, learning_starts: int) -> int:
    """
    Members after ``num_timesteps`` steps of an uninterrupted run with ``train_freq=1``: the merge at step ``k * C``
    needs a gradient step since the last merge, and the first gradient step follows step ``learning_starts + 1``.
    """
    return sum(1 for k in range(1, num_timesteps // interval + 1) if k * interval >= learning_starts + 2)


def expected_exploration(num_timesteps: int) -> float:
    return 0.05 + (1.0 - 0.05) * math.exp(-1e-3 * num_timesteps)


def _subprocess_env() -> dict[str, str]:
    # One torch thread; this tree's package first, whatever the working folder
    path = os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": path}


def run_python(code: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter; fail with its stderr."""
    env = _subprocess_env()
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def start_python(code: str, *args: str, cwd: Path | None = None) -> subprocess.Popen:
    env = _subprocess_env()
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=cwd or REPO,
    )


def wait_for(predicate: Any, process: subprocess.Popen, timeout: float = 90.0, interval: float = 0.01) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if process.poll() is not None:
            raise AssertionError(f"the training process ended early: {process.stderr.read()[-3000:]}")  # type: ignore[union-attr]
        if time.monotonic() > deadline:
            process.kill()
            raise AssertionError("timed out waiting for the training process")
        time.sleep(interval)


def kill(process: subprocess.Popen) -> None:
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    assert process.returncode == -signal.SIGKILL


def complete_checkpoints(folder: Path, prefix: str = "rl_model") -> list[int]:
    """Step counts of the checkpoints whose model and replay buffer were both written."""
    steps = []
    for path in folder.glob(f"{prefix}_*_steps.zip"):
        n = path.name[len(prefix) + 1 : -len("_steps.zip")]
        if n.isdigit() and (folder / f"{prefix}_replay_buffer_{n}_steps.pkl").is_file():
            steps.append(int(n))
    return sorted(steps)


# --- Crash safety: SIGKILL at a random moment, resume in a new process

TRAIN_UNTIL_KILLED = """
import sys
import torch as th
from stable_baselines3.common.callbacks import CheckpointCallback
from sb3_bdqn import BDQN, PrioritizedReplayBuffer

th.set_num_threads(1)
model = BDQN("MlpPolicy", "CartPole-v1", replay_buffer_class=PrioritizedReplayBuffer, **{kwargs})
model.learn(10**7, callback=CheckpointCallback(150, sys.argv[1], save_replay_buffer=True))
"""

RESUME_AND_REPORT = """
import json, sys
import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.save_util import load_from_pkl
from sb3_bdqn import BDQN

th.set_num_threads(1)
model_path, buffer_path, more = sys.argv[1], sys.argv[2], int(sys.argv[3])
raw_cache = load_from_pkl(buffer_path).target_cache  # as saved, before BDQN could recompute it
model = BDQN.load(model_path, env=gym.make("CartPole-v1"))
model.load_replay_buffer(buffer_path)
buffer = model.replay_buffer
size = buffer.size()
tree = buffer.sum_tree
leaves = np.asarray(tree.leaves)
with th.no_grad():
    obs = th.as_tensor(buffer.observations[:size, 0])
    next_obs = th.as_tensor(buffer.next_observations[:size, 0])
    target, next_target = model.q_net_target(obs).numpy(), model.q_net_target(next_obs).numpy()
report = dict(
    num_timesteps=model.num_timesteps,
    n_calls=model._n_calls,
    n_members=model.n_members,
    exploration_rate=model.exploration_rate,
    buffer_size=size,
    cache_version_matches=raw_cache.version == model.q_net_target.ensemble.fingerprint,
    cache_stale=int(raw_cache.n_stale),
    cache_error=float(max(np.abs(raw_cache.values[:size, 0] - target).max(),
                          np.abs(raw_cache.next_values[:size, 0] - next_target).max())),
    stored_priorities_positive=bool((leaves[:size] > 0).all()),
    empty_priorities_zero=bool((leaves[size:] == 0).all()),
    tree_total_error=abs(tree.total() - float(leaves.sum())) / max(float(leaves.sum()), 1e-12),
    tree_min_matches=tree.min() == float(leaves[leaves > 0].min()),
    max_priority_bounds=buffer.max_priority >= float(leaves.max()),
)
model.learn(more, reset_num_timesteps=False)
report.update(
    after_num_timesteps=model.num_timesteps, after_n_members=model.n_members, after_exploration=model.exploration_rate
)
print(json.dumps(report))
"""


def test_sigkill_at_a_random_moment_then_resume(small_settings, tmp_path):
    kwargs = dict(small_settings, policy_kwargs=POLICY_KWARGS, buffer_size=20_000, **EXPONENTIAL)
    process = start_python(TRAIN_UNTIL_KILLED.replace("{kwargs}", repr(kwargs)), str(tmp_path))
    wait_for(lambda: len(complete_checkpoints(tmp_path)) >= 2, process)
    time.sleep(random.Random(6).uniform(0.0, 1.0))  # a seeded random moment: during a step, a train or a save
    kill(process)

    # Every file in place of a checkpoint is complete: a killed save leaves only its hidden temporary file
    for path in tmp_path.glob("rl_model_*_steps.zip"):
        with zipfile.ZipFile(path) as archive:
            assert archive.testzip() is None, path
    assert all(path.name.startswith(".") for path in tmp_path.iterdir() if path.suffix == ".tmp")

    n = complete_checkpoints(tmp_path)[-1]
    more = 300
    done = run_python(
        RESUME_AND_REPORT,
        str(tmp_path / f"rl_model_{n}_steps.zip"),
        str(tmp_path / f"rl_model_replay_buffer_{n}_steps.pkl"),
        str(more),
    )
    report = json.loads(done.stdout.strip().splitlines()[-1])
    # Saved by the callback during step n: the state after step n - 1, whose transition is the last one stored
    steps = report["num_timesteps"]
    assert steps == n - 1 == report["n_calls"] == report["buffer_size"]
    assert report["n_members"] == expected_members(steps, 100, 50)
    assert report["exploration_rate"] == pytest.approx(expected_exploration(steps))
    # Cached targets saved complete and exact, for the saved ensemble
    assert report["cache_version_matches"] and report["cache_stale"] == 0 and report["cache_error"] < 1e-5
    # The PER tree: a positive priority for every stored transition, none elsewhere, consistent sums and minimum
    assert report["stored_priorities_positive"] and report["empty_priorities_zero"]
    assert report["tree_total_error"] < 1e-9 and report["tree_min_matches"] and report["max_priority_bounds"]
    # Training continues on schedule, as if uninterrupted
    assert report["after_num_timesteps"] == steps + more
    assert report["after_n_members"] == expected_members(steps + more, 100, 50)
    assert report["after_exploration"] == pytest.approx(expected_exploration(steps + more))


SAVE_FOREVER = """
import sys
import numpy as np
import torch as th
from sb3_bdqn import BDQN

th.set_num_threads(1)
model = BDQN("MlpPolicy", "CartPole-v1", buffer_size=300_000, learning_starts=10, target_update_interval=50, seed=0)
model.learn(200)
model.replay_buffer.pos, model.replay_buffer.full = 0, True  # the whole buffer counts: a save of ~20 MB
model.save(sys.argv[1] + "/model.zip")
model.save_replay_buffer(sys.argv[1] + "/buffer.pkl")
print("ready", flush=True)
while True:
    model.save_replay_buffer(sys.argv[1] + "/buffer.pkl")
    model.save(sys.argv[1] + "/model.zip")
"""


def test_sigkill_during_a_save_keeps_the_last_good_file(tmp_path):
    process = start_python(SAVE_FOREVER, str(tmp_path))
    assert process.stdout is not None
    assert process.stdout.readline().strip() == "ready", process.stderr.read()  # type: ignore[union-attr]
    good_model = (tmp_path / "model.zip").read_bytes()
    # Kill while the temporary file of a buffer save is being written
    wait_for(lambda: any(tmp_path.glob(".buffer.pkl.*.tmp")), process, interval=0.002)
    kill(process)
    buffer = load_from_pkl(tmp_path / "buffer.pkl")
    assert buffer.size() == 300_000 and buffer.target_cache is not None
    model = BDQN.load(tmp_path / "model.zip")
    assert model.num_timesteps == 200
    assert len((tmp_path / "model.zip").read_bytes()) == len(good_model)


def test_a_failing_writer_leaves_the_previous_file(make_model, tmp_path, monkeypatch):
    model = make_model()
    model.learn(150)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    good_model, good_buffer = (tmp_path / "model.zip").read_bytes(), (tmp_path / "buffer.pkl").read_bytes()
    model.learn(100, reset_num_timesteps=False)

    def failing_dump(obj: Any, file: Any, *args: Any, **kwargs: Any) -> None:
        file.write(b"half a pickle")
        raise OSError("No space left on device")

    def failing_save(obj: Any, file: Any, *args: Any, **kwargs: Any) -> None:
        file.write(b"half a tensor")
        raise OSError("No space left on device")

    monkeypatch.setattr(pickle, "dump", failing_dump)
    with pytest.raises(OSError, match="No space"):
        model.save_replay_buffer(tmp_path / "buffer.pkl")
    monkeypatch.undo()
    monkeypatch.setattr(th, "save", failing_save)
    with pytest.raises(OSError, match="No space"):
        model.save(tmp_path / "model.zip")
    monkeypatch.undo()
    assert (tmp_path / "model.zip").read_bytes() == good_model
    assert (tmp_path / "buffer.pkl").read_bytes() == good_buffer
    assert sorted(path.name for path in tmp_path.iterdir()) == ["buffer.pkl", "model.zip"]  # no temporary file left
    assert BDQN.load(tmp_path / "model.zip").num_timesteps == 150


def test_saves_to_file_objects_and_paths_without_suffix(make_model, tmp_path):
    model = make_model()
    model.learn(150)
    model_file, buffer_file = io.BytesIO(), io.BytesIO()
    model.save(model_file)
    model.save_replay_buffer(buffer_file)
    model_file.seek(0), buffer_file.seek(0)
    assert BDQN.load(model_file).n_members == model.n_members
    assert pickle.load(buffer_file).size() == 150
    model.save(tmp_path / "folder" / "model")  # SB3's rules: suffix added, folders created
    model.save_replay_buffer(tmp_path / "folder" / "buffer")
    assert {path.name for path in (tmp_path / "folder").iterdir()} == {"model.zip", "buffer.pkl"}


def test_saving_refuses_a_read_only_file_or_folder(make_model, tmp_path):
    model = make_model()
    model.learn(150)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    good = {name: (tmp_path / name).read_bytes() for name in ("model.zip", "buffer.pkl")}
    model.learn(100, reset_num_timesteps=False)
    # a read-only file (0444) in a writable folder: refused as open(path, "wb") refuses it (also for root), kept as it was
    for name in good:
        (tmp_path / name).chmod(0o444)
    for save, name in ((model.save, "model.zip"), (model.save_replay_buffer, "buffer.pkl")):
        with pytest.raises(PermissionError, match="read-only, mode 0o444") as error:
            save(tmp_path / name)
        assert error.value.filename == str(tmp_path / name)  # the target, not the temporary file
    with pytest.raises(PermissionError) as error:
        model.save(tmp_path / "model")  # SB3's suffix rule first: the target is model.zip
    assert error.value.filename == str(tmp_path / "model.zip")
    assert {name: (tmp_path / name).read_bytes() for name in good} == good
    assert sorted(path.name for path in tmp_path.iterdir()) == ["buffer.pkl", "model.zip"]  # no temporary file left
    # a file with a write bit for someone is still replaced, and keeps its bits
    (tmp_path / "model.zip").chmod(0o644)
    model.save(tmp_path / "model.zip")
    assert BDQN.load(tmp_path / "model.zip").num_timesteps == 250
    # a folder without write permission: neither a new file nor a replaced one (the temporary file cannot be made)
    folder = tmp_path / "read_only"
    folder.mkdir()
    model.save(folder / "old.zip")
    folder.chmod(0o555)
    try:
        for path in (folder / "new.zip", folder / "old.zip", folder / "missing" / "model.zip"):
            with pytest.raises(PermissionError, match="is not writable, mode 0o555") as error:
                model.save(path)
            assert error.value.filename == str(path)
        with pytest.raises(PermissionError) as error:
            model.save_replay_buffer(folder / "buffer.pkl")
        assert error.value.filename == str(folder / "buffer.pkl")
        assert sorted(path.name for path in folder.iterdir()) == ["old.zip"]
    finally:
        folder.chmod(0o755)


def test_saving_through_a_link_checks_the_link_target(make_model, tmp_path):
    model = make_model()
    model.learn(120)
    model.save(tmp_path / "real.zip")
    (tmp_path / "real.zip").chmod(0o444)
    (tmp_path / "link.zip").symlink_to(tmp_path / "real.zip")
    with pytest.raises(PermissionError) as error:
        model.save(tmp_path / "link.zip")
    assert error.value.filename == str(tmp_path / "real.zip")


def test_checkpoint_taken_during_a_step_is_the_previous_step(make_model, tmp_path):
    model = make_model(**EXPONENTIAL)
    model.learn(300, callback=CheckpointCallback(150, str(tmp_path), save_replay_buffer=True))
    checkpoint = BDQN.load(tmp_path / "rl_model_300_steps.zip", env=gym.make("CartPole-v1"))
    checkpoint.load_replay_buffer(tmp_path / "rl_model_replay_buffer_300_steps.pkl")
    # The callback runs in step 300 before its transition is stored and before its merge
    assert checkpoint.num_timesteps == 299 == checkpoint._n_calls == checkpoint.replay_buffer.size()
    assert checkpoint.n_members == expected_members(299, 100, 50) == model.n_members - 1
    assert checkpoint.exploration_rate == pytest.approx(expected_exploration(299))
    # Resuming redoes step 300: its merge follows
    checkpoint.learn(1, reset_num_timesteps=False)
    assert checkpoint.num_timesteps == 300 and checkpoint.n_members == model.n_members
    # Saved after learn (not inside a step), nothing is shifted
    model.save(tmp_path / "final.zip")
    assert BDQN.load(tmp_path / "final.zip").num_timesteps == 300


ZOO_TRAIN = ["--algo", "bdqn", "--env", "CartPole-v1", "--seed", "0", "--eval-freq", "-1", "-f", "logs"]
ZOO_PARAMS = [
    "-params",
    "policy_kwargs:dict(net_arch=[8])",
    "train_freq:1",
    "gradient_steps:1",
    "target_update_interval:100",
    "learning_starts:32",
    "batch_size:32",
    "buffer_size:10000",
]


@pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning")
def test_zoo_run_killed_resumes_from_its_last_checkpoint(tmp_path, monkeypatch, capsys):
    from sb3_bdqn.cli import main
    from sb3_bdqn.zoo import last_checkpoint

    code = "import sys; from sb3_bdqn.cli import main; sys.exit(main(sys.argv[1:]))"
    args = ["train", *ZOO_TRAIN, "-n", "1000000", "--save-freq", "200", "--save-replay-buffer", *ZOO_PARAMS]
    process = start_python(code, *args, cwd=tmp_path)
    run = tmp_path / "logs" / "bdqn" / "CartPole-v1_1"
    wait_for(lambda: len(complete_checkpoints(run)) >= 2, process, timeout=120)
    kill(process)

    checkpoint = last_checkpoint(run)
    assert checkpoint is not None and checkpoint.name == f"rl_model_{complete_checkpoints(run)[-1]}_steps.zip"
    saved = BDQN.load(checkpoint)
    steps, members = saved.num_timesteps, saved.n_members
    assert members == expected_members(steps, 100, 32) and saved._n_calls == steps

    monkeypatch.chdir(tmp_path)
    more = 300
    assert main(["train", *ZOO_TRAIN, "-n", str(more), "-i", str(checkpoint), "--save-replay-buffer", *ZOO_PARAMS]) == 0
    assert "Loading replay buffer of the checkpoint" in capsys.readouterr().out
    resumed = tmp_path / "logs" / "bdqn" / "CartPole-v1_2"
    model = BDQN.load(resumed / "CartPole-v1.zip")
    # RL Zoo's -i restarts the step counter; the merge schedule (_n_calls) and the member count continue
    assert model.num_timesteps == more and model._n_calls == steps + more
    assert model.n_members == members + sum(1 for s in range(1, more + 1) if (steps + s) % 100 == 0)
    assert load_from_pkl(resumed / "replay_buffer.pkl").size() == steps + more


# --- Non-finite values


class _Corrupting(gym.Wrapper):
    """Returns a NaN observation, an inf reward, or an observation of another shape or dtype at one step."""

    def __init__(self, env: gym.Env, at: int, what: str) -> None:
        super().__init__(env)
        self.at, self.what, self.steps = at, what, 0

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps == self.at:
            if self.what == "nan_obs":
                obs = np.array([0.0, np.nan, 0.0, 0.0], dtype=np.float32)
            elif self.what == "inf_reward":
                reward = math.inf
            elif self.what == "shape":
                obs = np.zeros(5, dtype=np.float32)
            elif self.what == "dtype":
                obs = obs.astype(np.float64)
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("what, name", [("nan_obs", "next observation"), ("inf_reward", "reward")])
def test_non_finite_environment_values_stop_training(make_model, what, name):
    model = make_model(_Corrupting(gym.make("CartPole-v1"), 250, what))
    with pytest.raises(NonFiniteError, match=rf"non-finite {name} .* at step 250 .* with 2 members"):
        model.learn(500)
    assert model.n_members == 2 and np.isfinite(model.q_net_target.ensemble.output_weight.numpy()).all()


def test_check_finite_off_skips_the_step_checks(make_model):
    model = make_model(_Corrupting(gym.make("CartPole-v1"), 250, "inf_reward"), check_finite=False)
    model.learn(280)  # no check at the step nor in the updates
    assert model.n_members == 2


class _CorruptResidual(BaseCallback):
    def __init__(self, at: int) -> None:
        super().__init__()
        self.at = at

    def _on_step(self) -> bool:
        if self.num_timesteps == self.at:
            with th.no_grad():
                next(self.model.policy.residual.parameters())[0, 0] = math.nan
        return True


@pytest.mark.parametrize("prioritized", [False, True], ids=["uniform", "per"])
def test_non_finite_loss_stops_training_before_a_merge(make_model, prioritized):
    kwargs = dict(replay_buffer_class=PrioritizedReplayBuffer) if prioritized else {}
    model = make_model(**kwargs)
    with pytest.raises(NonFiniteError, match=r"at step 250, gradient step 200, with 2 members"):
        model.learn(500, callback=_CorruptResidual(250))
    assert model.n_members == 2


def test_merge_refuses_a_non_finite_residual_even_without_checks(make_model):
    model = make_model(check_finite=False)
    model.learn(150)
    with th.no_grad():
        model.policy.residual[-1].bias[0] = math.inf
    with pytest.raises(NonFiniteError, match=r"non-finite parameters \(2.bias\) at step 150, with 1 members"):
        model.merge()
    assert model.n_members == 1
    ensemble = FusedEnsemble(4, 2, [8])
    with pytest.raises(ValueError, match="non-finite"):
        ensemble.append(model.policy.residual)
    assert ensemble.n_members == 0


# --- Long runs: member cap and memory budget


def test_max_members_stops_merging_and_training_goes_on(make_model, tmp_path):
    model = make_model(max_members=2)
    with pytest.warns(UserWarning, match="max_members=2 reached at step 300") as record:
        model.learn(700)
    assert sum("max_members" in str(warning.message) for warning in record) == 1  # once
    # No merge after the one at step 200; the residual trained after every step since
    assert model.n_members == 2 and model._boosting.updates == 700 - 200 + 1
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip", env=gym.make("CartPole-v1"))
    with pytest.warns(UserWarning, match="max_members=2 reached"):
        loaded.learn(100, reset_num_timesteps=False)
    assert loaded.max_members == 2 and loaded.n_members == 2


def test_memory_budget_warning(make_model):
    model = make_model(ensemble_memory_budget=10_000)
    member_bytes = model.q_net_target.ensemble.member_numel * 4  # [8] hidden: 58 parameters
    with pytest.warns(EnsembleMemoryWarning, match=rf"about 50 members .* {member_bytes} bytes each"):
        model.learn(5000, callback=lambda *_: False)  # stops at once: only the warning matters
    model.max_members = 10  # the projection is capped
    with warnings.catch_warnings():
        warnings.simplefilter("error", EnsembleMemoryWarning)
        model.learn(5000, callback=lambda *_: False)
    model.max_members, model.ensemble_memory_budget = None, None  # half of the machine's memory: far away
    with warnings.catch_warnings():
        warnings.simplefilter("error", EnsembleMemoryWarning)
        model.learn(5000, callback=lambda *_: False)


@pytest.mark.parametrize(
    "settings, steps, match",
    [
        (
            dict(target_update_interval=10_000),
            3000,
            r"target_update_interval=10000 schedules the next merge at step 10000.*"
            r"Set target_update_interval <= 3000",
        ),
        (
            dict(learning_starts=5000),
            3000,
            r"learning_starts=5000 puts the first gradient step after step 5001.*at step "
            r"3000.*Set learning_starts < 2999",
        ),
        (dict(gradient_steps=0), 3000, r"gradient_steps=0 collects transitions only.*Set gradient_steps >= 1"),
        (
            dict(target_update_interval=100, train_freq=200),
            150,
            r"train_freq=200 puts the first gradient step after step 200.*Set train_freq < 200",
        ),
    ],
)
def test_learn_warns_when_no_merge_can_happen(make_model, settings, steps, match):
    model = make_model(**settings)
    with pytest.warns(NoMergeWarning, match=r"BDQN: learn\(\d+\) cannot merge any residual, so no member is added: " + match):
        model.learn(steps, callback=lambda *_: False)  # stops at once: only the warning matters


def test_learn_does_not_warn_when_a_merge_can_happen(make_model):
    with warnings.catch_warnings():
        warnings.simplefilter("error", NoMergeWarning)
        model = make_model()  # merges every 100 steps from step 100 on
        model.learn(250)
        assert model.n_members == 2
        model.learn(60, reset_num_timesteps=False)  # the merge counter goes on: the next merge at step 300
        assert model.n_members == 3
        capped = make_model(target_update_interval=10_000, max_members=0)  # no merge by design: no warning
        capped.learn(100, callback=lambda *_: False)
        capped.learn(0)
    with pytest.warns(NoMergeWarning, match="the next merge at step 400, beyond the 50 steps of this learn"):
        model.learn(50, reset_num_timesteps=False)


@pytest.mark.parametrize("case", range(16))
def test_no_merge_warning_is_exact(make_model, case):
    # the warning comes exactly when the run merges nothing (random small settings)
    rng = random.Random(case)
    settings = dict(
        target_update_interval=rng.choice([10, 40, 100, 150]),
        learning_starts=rng.choice([0, 30, 90, 150]),
        train_freq=rng.choice([1, 3, 20]),
        gradient_steps=rng.choice([1, 1, -1, 0]),
    )
    env = make_vec_env("CartPole-v1", n_envs=rng.choice([1, 2]), seed=case)
    model = make_model(env=env, **settings)
    steps = rng.choice([20, 60, 120])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoMergeWarning)
        model.learn(steps)
    warned = [warning for warning in caught if issubclass(warning.category, NoMergeWarning)]
    assert bool(warned) == (model.n_members == 0), (settings, steps, env.num_envs, [str(w.message) for w in warned])


@pytest.mark.parametrize(
    "name, value", [("check_finite", "yes"), ("max_members", -1), ("max_members", 2.5), ("ensemble_memory_budget", 0)]
)
def test_bad_reliability_options(make_bdqn, name, value):
    with pytest.raises(ValueError, match=name):
        make_bdqn(**{name: value})


def test_options_are_saved_and_old_models_get_defaults(make_model, tmp_path):
    model = make_model(check_finite=False, max_members=7, ensemble_memory_budget=2**20)
    model.learn(150)
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip")
    assert (loaded.check_finite, loaded.max_members, loaded.ensemble_memory_budget) == (False, 7, 2**20)
    # A model saved before these options existed: the same zip without them in its data
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(files["data"])
    for name in ("check_finite", "max_members", "ensemble_memory_budget"):
        del data[name]
    files["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(tmp_path / "old.zip", "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    old = BDQN.load(tmp_path / "old.zip", env=gym.make("CartPole-v1"))
    assert (old.check_finite, old.max_members, old.ensemble_memory_budget) == (True, None, None)
    assert old.n_members == 1
    old.learn(100, reset_num_timesteps=False)
    assert old.n_members == 2


# --- Hostile inputs


def test_checkpoint_of_another_algorithm(tmp_path):
    DQN("MlpPolicy", "CartPole-v1", buffer_size=100).save(tmp_path / "dqn.zip")
    with pytest.raises(ValueError, match=r"BoostedQPolicy.*another algorithm"):
        BDQN.load(tmp_path / "dqn.zip")


@pytest.fixture(scope="module")
def saved(make_model, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("saved")
    model = make_model()
    model.learn(250)
    model.save(folder / "model.zip")
    model.save_replay_buffer(folder / "buffer.pkl")
    return folder


def _rewrite_zip(source: Path, target: Path, edit: Any) -> None:
    with zipfile.ZipFile(source) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    edit(files)
    with zipfile.ZipFile(target, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)


def _edit_policy(files: dict[str, bytes], edit: Any) -> None:
    state = th.load(io.BytesIO(files["policy.pth"]), weights_only=True)
    edit(state)
    buffer = io.BytesIO()
    th.save(state, buffer)
    files["policy.pth"] = buffer.getvalue()


def test_truncated_or_corrupted_zip(saved, tmp_path):
    data = (saved / "model.zip").read_bytes()
    (tmp_path / "truncated.zip").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated or corrupted"):
        BDQN.load(tmp_path / "truncated.zip")
    # A byte flipped inside a stored file: the zip's checksum catches it
    corrupted = bytearray(data)
    with zipfile.ZipFile(saved / "model.zip") as archive:
        info = archive.getinfo("policy.pth")
    corrupted[info.header_offset + 100 + info.compress_size // 2] ^= 0xFF  # inside the stored data
    (tmp_path / "corrupted.zip").write_bytes(bytes(corrupted))
    with pytest.raises(ValueError, match="truncated or corrupted"):
        BDQN.load(tmp_path / "corrupted.zip")


def test_edited_zip_with_non_finite_or_inconsistent_parameters(saved, tmp_path):
    def nan_member(state: dict[str, th.Tensor]) -> None:
        state["q_net.target.ensemble.output_weight"][3, 0] = math.nan

    _rewrite_zip(saved / "model.zip", tmp_path / "nan.zip", lambda files: _edit_policy(files, nan_member))
    with pytest.raises(NonFiniteError, match="output_weight"):
        BDQN.load(tmp_path / "nan.zip")
    assert BDQN.load(tmp_path / "nan.zip", check_finite=False).n_members == 2  # on request

    def drop_a_member(state: dict[str, th.Tensor]) -> None:
        state["q_net.target.ensemble.first_weight"] = state["q_net.target.ensemble.first_weight"][:8]

    _rewrite_zip(saved / "model.zip", tmp_path / "members.zip", lambda files: _edit_policy(files, drop_a_member))
    with pytest.raises(ValueError, match="size mismatch"):
        BDQN.load(tmp_path / "members.zip")


def _edit_data(files: dict[str, bytes], **values: Any) -> None:
    """Set entries of the zip's ``data`` JSON (a value ``SERIALIZED(obj)`` is stored as SB3 stores objects)."""
    data = json.loads(files["data"])
    data.update(values)
    files["data"] = json.dumps(data).encode()


def _serialized(obj: Any) -> dict[str, str]:
    import base64

    import cloudpickle

    return {":type:": str(type(obj)), ":serialized:": base64.b64encode(cloudpickle.dumps(obj)).decode()}


@pytest.mark.parametrize(
    "name, value, allowed",
    [
        ("exploration_rate", math.nan, r"a number in \[0, 1\]"),
        ("exploration_rate", 1.5, r"a number in \[0, 1\]"),
        ("num_timesteps", -5, "an integer >= 0"),
        ("num_timesteps", 2.5, "an integer >= 0"),
        ("_total_timesteps", None, "an integer >= 0"),
        ("_n_calls", -1, r"an integer >= 0 \(the merge schedule's counter\)"),
        ("_n_updates", math.inf, "an integer >= 0"),
        ("_episode_num", "3", "an integer >= 0"),
        ("_num_timesteps_at_start", -1, "an integer >= 0"),
        ("_current_progress_remaining", math.nan, "a number <= 1"),
        ("_stats_window_size", 0, "an integer >= 1"),
        ("start_time", math.nan, r"a number >= 0 \(nanoseconds\)"),
        ("_current_progress_remaining", 1.5, "a number <= 1"),
    ],
)
def test_edited_zip_with_a_bad_counter_or_exploration_rate(saved, tmp_path, name, value, allowed):
    _rewrite_zip(saved / "model.zip", tmp_path / "edited.zip", lambda files: _edit_data(files, **{name: value}))
    with pytest.raises(ValueError, match=rf"edited.zip.*: {name} must be {allowed}, got {re.escape(repr(value))}"):
        BDQN.load(tmp_path / "edited.zip")


@pytest.mark.parametrize(
    "name, value, match",
    [
        ("exploration_final_eps", math.nan, r"exploration_final_eps must be in \[0, 1\], got nan"),
        ("gamma", math.nan, r"gamma must be in \[0, 1\], got nan"),  # an option: the parameters' own check
        ("seed", -3, r"seed must be None or an integer in \[0, 2\*\*32\), got -3"),
        ("n_envs", 0, "n_envs must be an integer >= 1, got 0"),
        ("n_envs", 1.5, "n_envs must be an integer >= 1, got 1.5"),
        (
            "train_freq",
            _serialized(TrainFreq(0, TrainFrequencyUnit.STEP)),
            "train_freq must be a TrainFreq of an integer frequency >= 1",
        ),
        ("learning_rate", -1.0, "learning_rate must be a number >= 0 or a schedule, got -1.0"),
        ("target_update_interval", 0, "target_update_interval must be a positive integer"),
        (
            "lr_schedule",
            _serialized(lambda progress: math.nan),
            "learning_rate must be a number >= 0 or a schedule of them, got a schedule whose value at "
            "progress_remaining=0.0 is nan",
        ),
    ],
)
def test_edited_zip_with_a_bad_option_or_schedule(saved, tmp_path, name, value, match):
    # an option restored from the zip is checked as the parameter is; the learning rate's schedule at the saved progress
    edit: dict[str, Any] = {name: value}
    if name == "lr_schedule":  # SB3 rebuilds lr_schedule from learning_rate: a schedule saved as the learning rate
        edit = {"learning_rate": value}
    _rewrite_zip(saved / "model.zip", tmp_path / "edited.zip", lambda files: _edit_data(files, **edit))
    with pytest.raises(ValueError, match=match):
        BDQN.load(tmp_path / "edited.zip")


def test_edited_zip_with_bad_boosting_counters(make_model, saved, tmp_path):
    from sb3_bdqn.bdqn.boosting import Boosting

    model = BDQN.load(saved / "model.zip")
    assert model._boosting.updates > 0 and model.exploration_rate == pytest.approx(0.05)
    cases: list[tuple[dict[str, Any], str]] = [
        (dict(updates=-2), r"_boosting.updates must be an integer >= 0 \(the residual's gradient steps\), got -2"),
        (dict(bellman_sum=math.nan), "_boosting.bellman_sum must be a number >= 0"),
        (dict(first_bellman=-1.0), "_boosting.first_bellman must be None or a number >= 0"),
        (dict(stopped_at=1.5), "_boosting.stopped_at must be None or an integer >= 0"),
    ]
    for changes, match in cases:
        boosting = Boosting()
        boosting.__dict__.update(model._boosting.__dict__, **changes)
        _rewrite_zip(
            saved / "model.zip", tmp_path / "edited.zip", functools.partial(_edit_data, _boosting=_serialized(boosting))
        )
        with pytest.raises(ValueError, match=match):
            BDQN.load(tmp_path / "edited.zip")
    # early stopping's state
    stopping = make_model(boosting_stop=dict(criterion="bellman"))
    stopping.learn(250)
    stopping.save(tmp_path / "stopping.zip")
    for changes, match in [
        (dict(failures=-1), "_boosting.stopper.failures must be an integer >= 0"),
        (dict(history=[0.5, math.nan]), "_boosting.stopper.history must be a list of numbers >= 0"),
        (dict(patience=0), r"early stopping's state: BDQN: boosting_stop\['patience'\] must be an integer >= 1"),
    ]:
        stopping._boosting.stopper.__dict__.update(changes)
        boosting = stopping._boosting
        _rewrite_zip(
            tmp_path / "stopping.zip",
            tmp_path / "edited.zip",
            functools.partial(_edit_data, _boosting=_serialized(boosting)),
        )
        with pytest.raises(ValueError, match=match):
            BDQN.load(tmp_path / "edited.zip")
        stopping = BDQN.load(tmp_path / "stopping.zip")
    # measured values that training with check_finite=False can make non-finite are then accepted
    unchecked = BDQN.load(saved / "model.zip", check_finite=False)
    unchecked._boosting.bellman_sum = math.nan
    unchecked.save(tmp_path / "unchecked.zip")
    assert math.isnan(BDQN.load(tmp_path / "unchecked.zip")._boosting.bellman_sum)


def test_a_loaded_model_with_a_valid_state_is_unchanged(saved):
    model = BDQN.load(saved / "model.zip")
    assert model.num_timesteps == 250 and model._n_calls == 250 and 0.0 <= model.exploration_rate <= 1.0


def test_replay_buffer_of_another_environment(make_model, saved, tmp_path):
    model = BDQN.load(saved / "model.zip", env=gym.make("CartPole-v1"))
    model.load_replay_buffer(saved / "buffer.pkl")
    other = make_model("Acrobot-v1")
    other.learn(60)
    other.save_replay_buffer(tmp_path / "acrobot.pkl")
    with pytest.raises(ValueError, match=r"observation_space .* another environment"):
        model.load_replay_buffer(tmp_path / "acrobot.pkl")
    assert model.replay_buffer.size() == 250  # the buffer it had is kept
    two_envs = make_model(make_vec_env("CartPole-v1", n_envs=2))
    two_envs.learn(60)
    two_envs.save_replay_buffer(tmp_path / "two_envs.pkl")
    with pytest.raises(ValueError, match="2 environments, the model steps 1"):
        model.load_replay_buffer(tmp_path / "two_envs.pkl")
    data = (saved / "buffer.pkl").read_bytes()
    (tmp_path / "truncated.pkl").write_bytes(data[: len(data) // 3])
    with pytest.raises(ValueError, match="truncated or corrupted"):
        model.load_replay_buffer(tmp_path / "truncated.pkl")
    buffer = load_from_pkl(saved / "buffer.pkl")
    buffer.rewards[7] = math.nan
    save_to_pkl(tmp_path / "nan.pkl", buffer)
    with pytest.raises(NonFiniteError, match="reward"):
        model.load_replay_buffer(tmp_path / "nan.pkl")
    buffer = load_from_pkl(saved / "buffer.pkl")
    buffer.actions[3] = 2
    save_to_pkl(tmp_path / "actions.pkl", buffer)
    with pytest.raises(ValueError, match="actions outside the action space"):
        model.load_replay_buffer(tmp_path / "actions.pkl")
    assert model.replay_buffer.size() == 250


@pytest.mark.parametrize("what", ["shape", "dtype"])
def test_environment_changing_its_observations(make_model, what):
    model = make_model(_Corrupting(gym.make("CartPole-v1"), 120, what))
    with pytest.raises(ValueError, match="changed its observations at its step 120"):
        model.learn(300)


def test_vec_env_changing_its_observation_shape(make_model):
    env = make_vec_env(lambda: _Corrupting(gym.make("CartPole-v1"), 120, "shape"), n_envs=1)
    model = make_model(env)
    with pytest.raises(ValueError, match=r"at step 120 .* does not fit its observation space"):
        model.learn(300)


class _AnyActionEnv(gym.Env):
    observation_space = spaces.Box(-1, 1, (3,), np.float32)
    action_space = spaces.Discrete(3)

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action: Any) -> Any:  # does not validate the action
        return np.zeros(3, np.float32), 0.0, False, False, {}


def test_out_of_range_action_from_a_wrapped_predict(make_model):
    model = make_model(_AnyActionEnv(), learning_starts=0)
    predict = model.predict
    model.predict = lambda *args, **kwargs: (predict(*args, **kwargs)[0] + 3, None)  # type: ignore[method-assign]
    with pytest.raises(ValueError, match=r"action \[[345]\] stored at step 1 is outside the action space"):
        model.learn(10)


# --- Determinism and resume semantics


def _parameters(model: BDQN) -> dict[str, th.Tensor]:
    return {name: value.clone() for name, value in model.policy.state_dict().items()}


@pytest.mark.parametrize("cache_targets", [True, False], ids=["cached", "uncached"])
@pytest.mark.parametrize("variant", ["bdqn", "double", "per"])
def test_same_seed_same_parameters(make_model, variant, cache_targets):
    kwargs: dict[str, Any] = dict(target_update_interval=50, cache_targets=cache_targets)
    if variant == "double":
        kwargs["double_q"] = True
    if variant == "per":
        kwargs["replay_buffer_class"] = PrioritizedReplayBuffer
    runs = []
    for _ in range(2):
        model = make_model(**kwargs)
        model.learn(300)
        runs.append(_parameters(model))
    assert runs[0].keys() == runs[1].keys()
    for name in runs[0]:
        assert th.equal(runs[0][name], runs[1][name]), name
    assert runs[0]["q_net.target.ensemble.output_bias"].shape[0] == 5


def test_resume_is_deterministic_given_the_seed(saved):
    resumed = []
    for _ in range(2):
        model = BDQN.load(saved / "model.zip", env=gym.make("CartPole-v1"), seed=3)  # SB3 reseeds on load
        model.load_replay_buffer(saved / "buffer.pkl")
        model.learn(150, reset_num_timesteps=False)
        resumed.append(_parameters(model))
    for name in resumed[0]:
        assert th.equal(resumed[0][name], resumed[1][name]), name
