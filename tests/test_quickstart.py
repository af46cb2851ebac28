import json

import numpy as np

from sb3_bdqn import BDQN
from sb3_bdqn.quickstart import main


def test_quickstart_writes_curve_log_and_model(tmp_path, capsys):
    summary = main(["--out", str(tmp_path), "--n-timesteps", "600", "--n-eval-episodes", "1", "--no-progress-bar"])
    # C = 200 from hyperparams/bdqn.yml: 3 iterations, one greedy evaluation after each
    assert summary["n_timesteps"] == 600 and summary["n_members"] == 3
    evaluations = np.load(tmp_path / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [200, 400, 600]
    # 200-step episodes of unscaled Pendulum rewards: each in [-200 * 16.27, 0]
    assert np.all(evaluations["results"] <= 0) and np.all(evaluations["results"] >= -3300)
    assert summary["final_score"] == float(evaluations["results"][-1].mean())
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    png = (tmp_path / "learning_curve.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert list((tmp_path / "tensorboard" / "BDQN_1").glob("events.out.tfevents.*"))
    model = BDQN.load(tmp_path / "bdqn_pendulum.zip")
    assert model.n_members == 3 and model.policy.net_arch == [20]
    assert "greedy score" in capsys.readouterr().out
