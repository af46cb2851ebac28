import io

import numpy as np
import pytest
import torch as th

from sb3_bdqn import BDQN, BoostedQPolicy
from test_cnn_policy import SMALL_CNN, BrightnessEnv  # the image policy's small members and learnable environment


@pytest.fixture(params=[[8], [8, 6]], ids=["one_hidden", "two_hidden"])
def grown_model(make_bdqn, request) -> BDQN:
    model = make_bdqn(policy_kwargs=dict(net_arch=request.param))
    model.learn(750)
    assert model.n_members == 7
    return model


def _q_values(model_or_policy, obs: th.Tensor) -> th.Tensor:
    with th.no_grad():
        return model_or_policy.q_net(obs), model_or_policy.q_net_target(obs)


OBS = th.randn(32, 4, generator=th.Generator().manual_seed(0))


@pytest.fixture(params=["mlp_one_hidden", "mlp_two_hidden", "cnn"])
def saved_model(make_bdqn, request) -> tuple[BDQN, th.Tensor]:
    """A grown model of each policy kind and observations to compare its values on."""
    if request.param == "cnn":
        settings = dict(buffer_size=600, learning_starts=40, train_freq=2, target_update_interval=60)
        model = make_bdqn(BrightnessEnv(), policy="CnnPolicy", policy_kwargs=SMALL_CNN, **settings)
        model.learn(200)
        assert model.n_members == 3  # merges at 60, 120, 180
        return model, th.randint(0, 256, (7, 2, 36, 36), generator=th.Generator().manual_seed(0), dtype=th.uint8)
    model = make_bdqn(policy_kwargs=dict(net_arch=[8] if request.param == "mlp_one_hidden" else [8, 6]))
    model.learn(750)
    assert model.n_members == 7
    return model, OBS


def test_model_save_load(saved_model, tmp_path):
    """One save/load test for every policy: the values, the optimizer's state, and learning that goes on merging."""
    grown_model, obs = saved_model
    grown_model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip", env=grown_model.get_env())
    assert loaded.n_members == grown_model.n_members and type(loaded.policy) is type(grown_model.policy)
    for a, b in zip(_q_values(loaded, obs), _q_values(grown_model, obs), strict=True):
        assert th.equal(a, b)
    # optimizer state restored too
    state = grown_model.policy.optimizer.state_dict()
    loaded_state = loaded.policy.optimizer.state_dict()
    assert state["param_groups"] == loaded_state["param_groups"]
    for key, value in state["state"].items():
        assert th.equal(value["exp_avg"], loaded_state["state"][key]["exp_avg"])
    # training goes on from the loaded ensemble: one more member after one more interval
    loaded.learn(loaded.target_update_interval, reset_num_timesteps=False)
    assert loaded.n_members == grown_model.n_members + 1


def test_save_to_file_like(grown_model):
    buffer = io.BytesIO()
    grown_model.save(buffer)
    buffer.seek(0)
    assert BDQN.load(buffer).n_members == grown_model.n_members


def test_policy_save_load(grown_model, tmp_path):
    grown_model.policy.save(tmp_path / "policy.pt")
    policy = BoostedQPolicy.load(tmp_path / "policy.pt")
    assert policy.n_members == grown_model.n_members
    for a, b in zip(_q_values(policy, OBS), _q_values(grown_model, OBS), strict=True):
        assert th.equal(a, b)
    action, _ = policy.predict(OBS[0].numpy(), deterministic=True)
    expected, _ = grown_model.predict(OBS[0].numpy(), deterministic=True)
    assert action == expected


def test_get_set_parameters_resize(make_bdqn, grown_model):
    fresh = make_bdqn(policy_kwargs=grown_model.policy_kwargs)
    assert fresh.n_members == 0
    fresh.set_parameters(grown_model.get_parameters(), exact_match=True)
    assert fresh.n_members == grown_model.n_members
    for a, b in zip(_q_values(fresh, OBS), _q_values(grown_model, OBS), strict=True):
        assert th.equal(a, b)


def test_other_architecture_does_not_load_silently(make_bdqn, grown_model):
    other = make_bdqn(policy_kwargs=dict(net_arch=[5]))
    with pytest.raises(RuntimeError, match="size mismatch"):
        other.set_parameters(grown_model.get_parameters())


def test_continue_training_keeps_merging_on_schedule(grown_model, tmp_path):
    grown_model.save(tmp_path / "model.zip")
    grown_model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = BDQN.load(tmp_path / "model.zip", env=grown_model.get_env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == grown_model.replay_buffer.size()
    assert np.array_equal(loaded.replay_buffer.observations, grown_model.replay_buffer.observations)
    assert loaded.num_timesteps == 750
    loaded.learn(500, reset_num_timesteps=False)
    # merges at 800, 900, ..., 1200: five more
    assert loaded.num_timesteps == 1250
    assert loaded.n_members == 7 + 5


def test_load_keeps_hyperparameters(make_bdqn, tmp_path):
    model = make_bdqn(
        double_q=True,
        exploration_schedule_type="exponential",
        exploration_decay=0.001,
        max_grad_norm=None,
        policy_kwargs=dict(net_arch=[4], residual_init="zero_output", reset_optimizer=False),
    )
    model.learn(200)
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip")
    assert loaded.double_q and loaded.exploration_schedule_type == "exponential" and loaded.exploration_decay == 0.001
    assert loaded.max_grad_norm is None
    assert loaded.policy.residual_init == "zero_output" and not loaded.policy.reset_optimizer
    assert loaded.target_update_interval == 100
