"""
Cost of the corrective window (``trainable_members``), side by side in one run: ``learn(2000)`` on CartPole-v1
(``net_arch=[64]``, a merge every 100 steps, so 19 members) and then the time per gradient step of the grown model
(``model.train(300, 32)``, the best of 5, this thread's CPU time), for ``trainable_members`` 1 (the default: NumPy
step, cached targets), 1 with autograd and no cache, 2 and 3 (autograd, the frozen members' sum cached), and 2 and 3
without cached targets (every batch evaluates all the frozen members); with the trainable parameters and the floats of
the optimizer's state. Usage::

    python benchmarks/window_cost.py [--steps 2000] [--repeats 5]
"""

import argparse
import time

from _common import machine

from sb3_bdqn import BDQN

ARMS = {
    "1": dict(trainable_members=1),
    "1, numpy_update=False, cache_targets=False": dict(trainable_members=1, numpy_update=False, cache_targets=False),
    "2": dict(trainable_members=2),
    "3": dict(trainable_members=3),
    "2, cache_targets=False": dict(trainable_members=2, cache_targets=False),
    "3, cache_targets=False": dict(trainable_members=3, cache_targets=False),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(machine())
    models = {}
    for name, kwargs in ARMS.items():
        model = BDQN(
            "MlpPolicy",
            "CartPole-v1",
            learning_starts=100,
            target_update_interval=100,
            seed=0,
            policy_kwargs=dict(net_arch=[64]),
            **kwargs,
        )
        start = time.thread_time()
        model.learn(args.steps)
        learn_s = time.thread_time() - start
        params = sum(param.numel() for param in model.policy.trainable_parameters())
        state = sum(value.numel() for entry in model.policy.optimizer.state.values() for value in entry.values())
        print(f"trainable_members={name}: learn {learn_s:.2f} s CPU, {model.n_members} members, {params} trainable "
              f"parameters, {state} optimizer-state values")  # fmt: skip
        models[name] = model
    times: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.repeats):
        for name, model in models.items():
            start = time.thread_time()
            model.train(300, 32)
            times[name].append((time.thread_time() - start) / 300 * 1e3)
    for name, values in times.items():
        print(f"trainable_members={name}: {min(values):.2f} ms per gradient step (best of {args.repeats})")


if __name__ == "__main__":
    main()
