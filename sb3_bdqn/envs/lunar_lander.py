"""Lunar Lander (discrete) for the thesis' complex-environment protocol (§4.1.2, §4.2.4).

Importing this module imports Box2D; :mod:`sb3_bdqn.envs` therefore only imports it on first use.
"""

from gymnasium.utils import EzPickle

from sb3_bdqn.extras import require_extra

require_extra("box2d", "The Lunar Lander")

from gymnasium.envs.box2d.lunar_lander import LunarLander  # noqa: E402

__all__ = ["LunarLanderThesisEnv"]


class LunarLanderThesisEnv(LunarLander):
    """
    Gymnasium's ``LunarLander`` (as in ``LunarLander-v3``), always with the 4 discrete actions
    (do nothing, fire left engine, fire main engine, fire right engine).

    Dynamics and reward are gymnasium's. The thesis protocol differs only in episode lengths,
    which the registrations set: ``sb3_bdqn/LunarLanderThesis-v0`` cuts training episodes after
    2,000 steps, ``sb3_bdqn/LunarLanderThesisEval-v0`` cuts evaluation episodes after 500 steps
    (``LunarLander-v3``: 1,000).

    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``.
    :param gravity: Gravitational constant, in ``(-12, 0)``.
    :param enable_wind: Whether to apply wind and turbulence (off in the thesis).
    :param wind_power: Maximal magnitude of linear wind, if enabled.
    :param turbulence_power: Maximal magnitude of rotational wind, if enabled.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        gravity: float = -10.0,
        enable_wind: bool = False,
        wind_power: float = 15.0,
        turbulence_power: float = 1.5,
    ) -> None:
        super().__init__(
            render_mode=render_mode,
            continuous=False,
            gravity=gravity,
            enable_wind=enable_wind,
            wind_power=wind_power,
            turbulence_power=turbulence_power,
        )
        # The base class recorded its own positional arguments (including ``continuous``);
        # record ours so that pickling / copying rebuilds this class with the right arguments.
        EzPickle.__init__(self, render_mode, gravity, enable_wind, wind_power, turbulence_power)
