"""Mountain Car for the thesis' sparse-reward protocol (§4.1.2, §4.2.3)."""

from gymnasium.envs.classic_control.mountain_car import MountainCarEnv

__all__ = ["MountainCarThesisEnv"]


class MountainCarThesisEnv(MountainCarEnv):
    """
    Gymnasium's ``MountainCarEnv`` unchanged: 3 actions (push left, no push, push right), reward -1 per step,
    termination when the car reaches the goal (``position >= 0.5``).

    The difference lies in the registration: ``sb3_bdqn/MountainCarThesis-v0`` has **no** time limit
    (``max_episode_steps=None``, whereas ``MountainCar-v0`` truncates after 200 steps), because the
    thesis runs every episode until the goal is reached. The first episode of an untrained agent
    therefore takes on the order of 10,000 steps. Pass ``max_episode_steps=N`` to ``gym.make`` to get a cut-off.

    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
    :param goal_velocity: Minimal velocity at the goal position for the episode to terminate (gymnasium's default 0).
    """

    def __init__(self, render_mode: str | None = None, goal_velocity: float = 0.0) -> None:
        super().__init__(render_mode=render_mode, goal_velocity=goal_velocity)
