"""
The ``conftest.py`` that ``scripts/run_sb3_suite.py`` writes into SB3's ``tests/``: SB3's tests with
``stable_baselines3.DQN`` replaced by ``sb3_bdqn.BDQN`` (nothing else of SB3 is changed).

A test that counts every warning (``recwarn``) sees ``NoMergeWarning`` set aside: SB3's tests learn for a few hundred
steps at DQN's default ``target_update_interval`` of 10,000, where BDQN warns that no member can be merged
(``test_save_load.py::test_warn_buffer`` asserts that a 50-step ``learn`` warns of nothing); the warning is
tested by the project's own tests, and every other warning is still counted.

The tests whose premise contradicts BDQN are marked as expected failures, strictly (one that passes is reported
as a failure), with the reason; ``docs/modules/bdqn.md`` ("Differences from DQN") has the details, and
``tests/test_dropin_sb3_suite.py`` checks their other assertions on BDQN.
"""

import warnings

import pytest
import stable_baselines3
import stable_baselines3.dqn

from sb3_bdqn import BDQN
from sb3_bdqn.bdqn.options import NoMergeWarning

stable_baselines3.DQN = BDQN  # type: ignore[misc]
stable_baselines3.dqn.DQN = BDQN  # type: ignore[misc]

#: The SB3 tests whose premise contradicts BDQN, by node id: the reason
PREMISE_CONTRADICTIONS = {
    "tests/test_cnn.py::test_features_extractor_target_net[False-BDQN]": (
        "q_net and q_net_target are taken to pair up parameter by parameter (the target a copy of q_net) and a target "
        "update to leave q_net's parameters as they are; BDQN's q_net is Q^T + Q^R (the target's members and the "
        "residual) and Q^T grows by a member at each merge"
    ),
    "tests/test_train_eval_mode.py::test_dqn_train_with_batch_norm": (
        "the target is taken to have one batch norm, a copy of q_net's, whose running statistics are copied at every "
        "target update even with tau=0; BDQN's target is the sum of frozen members, each with the statistics it had "
        "when it was merged, which never change (with tau=0 no member is added)"
    ),
    "tests/test_train_eval_mode.py::test_offpolicy_collect_rollout_batch_norm[BDQN]": (
        "q_net and q_net_target are taken to have one features extractor each; with a trainable extractor every BDQN "
        "member has its own (q_net.residual.extractor is the residual's), and the target before its first merge has none"
    ),
    "tests/test_train_eval_mode.py::test_predict_with_dropout_batch_norm[CartPole-v1-BDQN]": (
        "q_net and q_net_target are taken to have one features extractor each; with a trainable extractor every BDQN "
        "member has its own (q_net.residual.extractor is the residual's), and the target before its first merge has none"
    ),
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        reason = PREMISE_CONTRADICTIONS.get(item.nodeid)
        if reason is not None:
            item.add_marker(pytest.mark.xfail(reason=f"premise contradicts BDQN: {reason}", strict=True))


@pytest.fixture(autouse=True)
def _no_merge_warning_set_aside(request: pytest.FixtureRequest) -> None:
    if "recwarn" in request.fixturenames:
        request.getfixturevalue("recwarn")  # its filters first: this one goes in front of them
        warnings.filterwarnings("ignore", category=NoMergeWarning)
