"""TorchRL transforms of LEAST."""

from torchrl_least.transforms.least import LEAST

__all__ = ["LEAST"]
