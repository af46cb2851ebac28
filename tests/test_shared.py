"""Behaviour that BDQN and BaselineDQN share, tested on both (``make_algorithm`` is parametrised over them)."""

import math
import warnings

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.utils import LinearSchedule

from sb3_bdqn import BaselineDQN, PrioritizedReplayBuffer


class ExplorationRates(BaseCallback):
    """Records ``(num_timesteps, exploration_rate)`` at every step (the rate set by the previous step)."""

    def __init__(self) -> None:
        super().__init__()
        self.rates: list[tuple[int, float]] = []

    def _on_step(self) -> bool:
        self.rates.append((self.model.num_timesteps, self.model.exploration_rate))
        return True


def test_linear_exploration_is_sb3s(make_algorithm):
    model = make_algorithm(exploration_fraction=0.5, exploration_final_eps=0.1)
    callback = ExplorationRates()
    model.learn(200, callback=callback)
    schedule = LinearSchedule(1.0, 0.1, 0.5)
    for step, rate in callback.rates[1:]:
        assert rate == pytest.approx(schedule(1.0 - (step - 1) / 200))
    assert model.exploration_rate == pytest.approx(0.1)


def test_exponential_exploration_follows_the_thesis_formula(make_algorithm, tmp_path):
    settings = dict(exploration_schedule_type="exponential", exploration_decay=1e-2, exploration_final_eps=0.05)
    model = make_algorithm(**settings)
    callback = ExplorationRates()
    model.learn(300, callback=callback)
    for step, rate in callback.rates[1:]:
        assert rate == pytest.approx(0.05 + (1.0 - 0.05) * math.exp(-1e-2 * (step - 1)))
    assert model.exploration_rate == pytest.approx(0.05 + 0.95 * math.exp(-1e-2 * 300))
    # a loaded model goes on with the same schedule
    model.save(tmp_path / "model.zip")
    loaded = type(model).load(tmp_path / "model.zip", env=model.get_env())
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 400
    assert loaded.exploration_rate == pytest.approx(0.05 + 0.95 * math.exp(-1e-2 * 400))


def test_an_exponential_schedule_that_never_decays_warns(algorithm, make_algorithm):
    # decay 0 is a constant rate (allowed, with a warning); a negative decay is refused
    with pytest.warns(UserWarning, match=rf"^{algorithm.__name__}: .*exploration_decay=0 keeps exploration_initial_eps"):
        model = make_algorithm(exploration_schedule_type="exponential", exploration_decay=0.0, exploration_initial_eps=0.3)
    model.learn(50)
    assert model.exploration_rate == pytest.approx(0.3)
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__}: exploration_decay must be a number >= 0"):
        make_algorithm(exploration_schedule_type="exponential", exploration_decay=-1e-3)


@pytest.mark.parametrize("schedule", ["cosine", None])
def test_unknown_exploration_schedule_is_refused(algorithm, make_algorithm, schedule):
    expected = rf"^{algorithm.__name__}: exploration_schedule_type must be one of \('linear', 'exponential'\)"
    with pytest.raises(ValueError, match=expected):
        make_algorithm(exploration_schedule_type=schedule)


def test_save_load_keeps_the_settings_and_the_greedy_actions(algorithm, make_algorithm, tmp_path):
    settings = dict(exploration_schedule_type="exponential", exploration_decay=1e-2, exploration_final_eps=0.05)
    model = make_algorithm(IdentityEnv(4), replay_buffer_class=PrioritizedReplayBuffer, **settings)
    model.learn(300)
    expected = 0.05 + (1.0 - 0.05) * math.exp(-1e-2 * model.num_timesteps)
    assert model.exploration_rate == pytest.approx(expected)
    model.save(tmp_path / "model.zip")
    loaded = algorithm.load(tmp_path / "model.zip", env=IdentityEnv(4), device="cpu")
    assert loaded.exploration_schedule_type == "exponential" and loaded.exploration_decay == 1e-2
    assert loaded.double_q is False and loaded.replay_buffer_class is PrioritizedReplayBuffer
    observations = np.arange(4)
    actions, _ = model.predict(observations, deterministic=True)
    assert np.array_equal(actions, loaded.predict(observations, deterministic=True)[0])
    loaded.learn(100, reset_num_timesteps=False)
    expected = 0.05 + (1.0 - 0.05) * math.exp(-1e-2 * loaded.num_timesteps)
    assert loaded.num_timesteps == 400 and loaded.exploration_rate == pytest.approx(expected)

    double = make_algorithm(IdentityEnv(4), double_q=True)
    double.save(tmp_path / "double.zip")
    assert algorithm.load(tmp_path / "double.zip", device="cpu").double_q is True


def test_n_steps_passed_to_prioritized_buffer(make_algorithm):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # SB3's "n_steps is ignored" warning must not fire
        model = make_algorithm(n_steps=3, gamma=0.9, replay_buffer_class=PrioritizedReplayBuffer)
    buffer = model.replay_buffer
    assert isinstance(buffer, PrioritizedReplayBuffer) and buffer.n_steps == 3 and buffer.gamma == 0.9
    model.learn(200)
    discounts = buffer.sample(64).discounts
    assert discounts is not None
    # gamma ** k for a return of k steps (k < 3 where the episode ended)
    assert np.allclose(discounts.numpy(), 0.9 ** np.round(np.log(discounts.numpy()) / np.log(0.9)))
    assert np.isclose(discounts.numpy(), 0.9**3).any()


def test_predict_shapes(make_algorithm):
    model = make_algorithm(policy_kwargs=dict(net_arch=[16]))
    env = model.get_env()
    obs = env.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,)
    single, _ = model.predict(obs[0], deterministic=True)
    assert single.shape == ()
    batch, _ = model.predict(np.repeat(obs, 5, axis=0))
    assert batch.shape == (5,)
    model.exploration_rate = 1.0
    batch, _ = model.predict(np.repeat(obs, 5, axis=0))
    assert batch.shape == (5,)
    assert all(0 <= int(a) < 2 for a in batch)


@pytest.mark.parametrize("double_q", [False, True])
def test_deterministic_with_seed(make_algorithm, double_q):
    params = []
    for _ in range(2):
        model = make_algorithm(double_q=double_q, policy_kwargs=dict(net_arch=[16]))
        model.learn(500)
        params.append(th.nn.utils.parameters_to_vector(model.policy.parameters()).detach())
    assert params[0].shape == params[1].shape
    assert th.equal(params[0], params[1])


def test_learn_tb_log_name(algorithm, make_algorithm, tmp_path):
    model = make_algorithm(tensorboard_log=str(tmp_path), policy_kwargs=dict(net_arch=[16]))
    model.learn(200)
    assert (tmp_path / f"{algorithm.__name__}_1").is_dir()


@pytest.mark.parametrize("prioritized", [False, True])
def test_n_step_returns_do_not_run_across_a_reset(algorithm, make_algorithm, prioritized):
    if algorithm is BaselineDQN and not prioritized:
        pytest.skip("BaselineDQN's default n-step buffer is SB3's, which is not indexed")
    buffer_class = PrioritizedReplayBuffer if prioritized else None  # None: the algorithm's default
    model = make_algorithm(n_steps=3, replay_buffer_class=buffer_class, policy_kwargs=dict(net_arch=[16]))
    model.learn(125)
    buffer = model.replay_buffer
    last = buffer.pos - 1
    assert not buffer.dones[last - 1 : last + 1, 0].any()  # the episode is running (seed 0)
    model.learn(5)  # the environment is reset: the stored episode ends at its last stored transition
    assert buffer.timeouts[last, 0] == 1.0 and not buffer.dones[last, 0]
    last_indices, *_ = buffer._n_step_returns(np.array([last - 1]), None)
    assert last_indices[0] == last  # the 3-step return stops there and bootstraps from its next observation
