"""The README's first example learns: the score it prints is the greedy score of the policy it trains."""

import ast
import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from sb3_bdqn import BDQN
from sb3_bdqn.zoo_config import load_hyperparams, model_kwargs

REPO = Path(__file__).resolve().parent.parent
README = (REPO / "README.md").read_text()


def _first_example() -> str:
    match = re.search(r"```python\n(.*?)```", README, re.DOTALL)
    assert match is not None
    return match.group(1)


def test_readme_names_the_command_zoo_and_results() -> None:
    assert "sb3-bdqn train" in README and "RL Zoo" in README and "docs/results.md" in README
    # The Quickstart's two commands
    assert "make pendulum   # main job" in README and "make test       # the test suite" in README


def test_first_example_has_the_zoo_settings_of_cartpole() -> None:
    # The README says that `sb3-bdqn train --algo bdqn --env CartPole-v1` trains with the example's settings
    tree = ast.parse(_first_example())
    call = next(
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "BDQN"
    )
    policy, env_id = (ast.literal_eval(argument) for argument in call.args)
    example = {keyword.arg: ast.literal_eval(keyword.value) for keyword in call.keywords if keyword.arg != "policy_kwargs"}
    policy_kwargs = next(keyword.value for keyword in call.keywords if keyword.arg == "policy_kwargs")
    example["policy_kwargs"] = eval(compile(ast.Expression(policy_kwargs), "README", "eval"), {"dict": dict})
    learn = next(
        node
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "learn"
    )
    zoo = load_hyperparams("bdqn", env_id)
    assert ast.literal_eval(learn.args[0]) == zoo["n_timesteps"]
    zoo = model_kwargs(zoo)
    assert policy == zoo.pop("policy")
    # the example's own choices: where it logs, its seed and how much it prints; it leaves gamma at BDQN's default
    own = {key: example.pop(key) for key in ("tensorboard_log", "seed", "verbose")}
    assert own == {"tensorboard_log": "runs/tb", "seed": 0, "verbose": 0}
    assert zoo.pop("gamma") == inspect.signature(BDQN).parameters["gamma"].default
    assert example == zoo


@pytest.mark.slow
def test_first_example_learns_cartpole(tmp_path: Path) -> None:
    code = _first_example()
    expected = float(re.search(r"# greedy score ([\d.]+)", code).group(1))  # type: ignore[union-attr]
    # One thread, as the README's own run (with two test workers on two cores, more threads only contend)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-3000:]
    score = float(re.search(r"greedy score ([\d.]+)", result.stdout).group(1))  # type: ignore[union-attr]
    # CartPole-v1's greedy policy holds the pole for at least 200 of 500 steps; the README prints its own run's score
    assert score >= 200 and expected >= 200, result.stdout
    assert (tmp_path / "runs" / "tb").is_dir()


def _readme_example_script():
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import readme_example
    finally:
        sys.path.pop(0)
    return readme_example


def test_readme_example_script_runs_the_example_on_each_seed() -> None:
    script = _readme_example_script()
    code = script.example(README)
    assert code == _first_example()
    # only the model's seed changes; the evaluation environment keeps its own
    on_three = script.with_seed(code, 3)
    assert on_three.replace("    seed=3,\n", "    seed=0,\n") == code and 'make_vec_env("CartPole-v1", seed=1)' in on_three
    with pytest.raises(ValueError, match="one line 'seed=0,'"):
        script.with_seed(code.replace("    seed=0,\n", ""), 3)
    assert script.SEEDS == (0, 1, 2, 3, 4)
    assert script.COLUMNS == ("seed", "score", "std", "n_members", "wall_s", "cpu_s", "commit", "date")


def test_the_readme_quotes_the_runs_of_its_example() -> None:
    # the README's numbers are those of docs/data/readme_example.csv (scripts/readme_example.py, seeds 0-4)
    script = _readme_example_script()
    runs = pd.read_csv(script.DATA)
    assert list(runs.columns) == list(script.COLUMNS) and runs["seed"].tolist() == list(script.SEEDS)
    seed0 = runs.set_index("seed").loc[0]
    # the example's own comment: seed 0's score, and its members below
    comment = re.search(r"# greedy score ([\d.]+) \+- ([\d.]+) \(seed 0", _first_example())
    assert comment is not None and (float(comment[1]), float(comment[2])) == (round(seed0.score, 1), round(seed0["std"], 1))
    text = " ".join(README.split())
    assert f"{int(seed0.n_members)} members after 50,000 steps; about three minutes on a CPU" in text
    assert runs["n_members"].eq(seed0.n_members).all() and 150 <= runs["cpu_s"].median() <= 210
    # seeds 0 to 4: each seed's score in order, then their mean
    quoted = re.search(r"over seeds 0 to 4 this example scores ([^(]*)\(", text)
    assert quoted is not None
    numbers = [float(value) for value in re.findall(r"\d+\.\d", quoted[1])]
    assert numbers == [*runs["score"].round(1), round(runs["score"].mean(), 1)]
