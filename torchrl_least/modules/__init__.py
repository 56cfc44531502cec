"""TensorDict modules of LEAST: the value hook and the adaptive exploration noise."""

from torchrl_least.modules.noise import AdaptiveGaussianNoise
from torchrl_least.modules.value_hook import LEASTValueHook

__all__ = ["AdaptiveGaussianNoise", "LEASTValueHook"]
