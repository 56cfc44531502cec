"""torchrl_least: LEAST ("learn to stop", ICML 2025) for TorchRL."""

from torchrl_least import functional
from torchrl_least.keys import LEAST_KEYS, LeastKeys
from torchrl_least.modules import AdaptiveGaussianNoise, LEASTValueHook
from torchrl_least.reflection_set import ColumnStatistics, ReflectionSet
from torchrl_least.stop_rule import StopRule
from torchrl_least.transforms import LEAST

__all__ = [
    "LEAST",
    "LEAST_KEYS",
    "AdaptiveGaussianNoise",
    "ColumnStatistics",
    "LEASTValueHook",
    "LeastKeys",
    "ReflectionSet",
    "StopRule",
    "functional",
]

__version__ = "0.1.0"
