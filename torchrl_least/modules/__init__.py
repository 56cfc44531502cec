"""TensorDict modules of LEAST: the value hook and the adaptive exploration noise, and a faster SAC draw."""

from torchrl_least.modules.noise import AdaptiveGaussianNoise
from torchrl_least.modules.sampling import TanhNormalSampler
from torchrl_least.modules.value_hook import LEASTValueHook

__all__ = ["AdaptiveGaussianNoise", "LEASTValueHook", "TanhNormalSampler"]
