"""Sphinx configuration for sb3-bdqn (MyST Markdown pages, autodoc for the API)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

from sb3_bdqn import __version__

project = "sb3-bdqn"
author = "sb3-bdqn developers"
copyright = "2026, sb3-bdqn developers"
version = release = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3
exclude_patterns = ["_build"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
# Every reference must resolve (``sphinx -n -W``). The build has no network, so no intersphinx: the names of other
# projects that signatures and docstrings mention are listed here one by one, nothing else is ignored.
nitpicky = True
_EXTERNAL = {
    "py:class": [
        # Python
        "collections.abc.Callable",
        "collections.abc.Iterable",
        "collections.abc.Iterator",
        "collections.abc.Mapping",
        "collections.abc.Sequence",
        "typing.Protocol",
        "argparse.ArgumentParser",
        "io.BufferedIOBase",
        "os.PathLike",
        "pathlib.Path",
        # NumPy, pandas, PyTorch
        "numpy.ndarray",
        "pandas.core.frame.DataFrame",
        "pandas.core.series.Series",
        "torch.Tensor",
        "torch.device",
        "torch.nn.modules.container.ModuleList",
        "torch.nn.modules.container.Sequential",
        "torch.nn.modules.linear.Linear",
        "torch.nn.modules.normalization.LayerNorm",
        "torch.nn.modules.module.Module",
        "torch.nn.parameter.Parameter",
        "torch.optim.optimizer.Optimizer",
        # Gymnasium
        "gymnasium.core.Env",
        "gymnasium.core.ObservationWrapper",
        "gymnasium.core.Wrapper",
        "gymnasium.spaces.box.Box",
        "gymnasium.spaces.dict.Dict",
        "gymnasium.spaces.discrete.Discrete",
        "gymnasium.spaces.space.Space",
        # Optuna
        "optuna.trial._trial.Trial",
        # Stable-Baselines3
        "stable_baselines3.common.base_class.BaseAlgorithm",
        "stable_baselines3.common.buffers.DictReplayBuffer",
        "stable_baselines3.common.buffers.NStepReplayBuffer",
        "stable_baselines3.common.buffers.ReplayBuffer",
        "stable_baselines3.common.callbacks.BaseCallback",
        "stable_baselines3.common.logger.Logger",
        "stable_baselines3.common.noise.ActionNoise",
        "stable_baselines3.common.off_policy_algorithm.OffPolicyAlgorithm",
        "stable_baselines3.common.policies.BasePolicy",
        "stable_baselines3.common.torch_layers.BaseFeaturesExtractor",
        "stable_baselines3.common.type_aliases.DictReplayBufferSamples",
        "stable_baselines3.common.type_aliases.ReplayBufferSamples",
        "stable_baselines3.common.type_aliases.RolloutReturn",
        "stable_baselines3.common.type_aliases.TrainFreq",
        "stable_baselines3.common.vec_env.base_vec_env.VecEnv",
        "stable_baselines3.common.vec_env.vec_normalize.VecNormalize",
        "stable_baselines3.dqn.dqn.DQN",
        "stable_baselines3.dqn.policies.DQNPolicy",
        # short names in the docstrings that SB3's classes and PyTorch's Module.forward give their subclasses
        "BaseCallback",
        "Module",
        "VecEnv",
    ],
    "py:func": ["ray.remote", "scipy.stats.bootstrap"],
}
nitpick_ignore = [(role, name) for role, names in _EXTERNAL.items() for name in names]

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-bdqn {__version__}"
