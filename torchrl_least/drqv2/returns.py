"""n-step returns that stop at an episode's end: no bootstrap after termination, bootstrap after truncation."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["bootstrap_discount", "n_step_return"]


def n_step_return(reward: Tensor, terminated: Tensor, done: Tensor, gamma: float) -> tuple[Tensor, Tensor, Tensor]:
    """The discounted n-step reward of the first transition of each window, cut at the episode's end.

    ``reward``, ``terminated`` and ``done`` hold, along their last dimension, the ``n`` consecutive
    transitions starting at the sampled one (``done``: the episode ended after that transition, by
    termination, time limit or a LEAST cut). The window is cut after the first ``done``: with ``m``
    the transitions kept (``1 <= m <= n``),

    ``R = sum_{j < m} gamma^j r_j``, bootstrapped from the observation ``m`` steps later with
    ``gamma^m (1 - terminated_{m-1})`` (see :func:`bootstrap_discount`).

    A truncated transition (time limit, LEAST cut) ends the window but is not absorbing: the target
    still bootstraps from its next observation, which is the point of cutting with ``truncated``.
    DrQ-v2's own buffer never samples a window that crosses an episode's end (its episodes all last
    the time limit); with LEAST's cuts, episodes end anywhere, so the window is cut instead.

    Args:
        reward: ``(*batch, n)`` rewards.
        terminated: ``(*batch, n)`` bool, the transition reached an absorbing state.
        done: ``(*batch, n)`` bool, the episode ended after the transition (``terminated`` implies it).
        gamma: the per-step discount.

    Returns:
        ``(R, m, terminated)``: the ``(*batch, 1)`` n-step reward, the ``(*batch, 1)`` int64 number
        of steps to the bootstrap observation, and whether the last kept transition terminated.

    Examples:
        >>> import torch
        >>> reward = torch.tensor([[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
        >>> done = torch.tensor([[False, False, False], [False, True, False]])
        >>> R, m, term = n_step_return(reward, torch.zeros_like(done), done, gamma=0.5)
        >>> R.squeeze(-1).tolist(), m.squeeze(-1).tolist()
        ([1.75, 1.5], [3, 2])
    """
    if reward.shape != terminated.shape or reward.shape != done.shape:
        raise ValueError(
            f"reward, terminated and done must have one shape, got {tuple(reward.shape)}, "
            f"{tuple(terminated.shape)} and {tuple(done.shape)}"
        )
    done = done | terminated
    n = reward.shape[-1]
    # alive[..., j]: transition j still belongs to the sampled transition's episode.
    ended = done.long().cumsum(-1)
    alive = (ended - done.long()) == 0
    discounts = gamma ** torch.arange(n, device=reward.device, dtype=reward.dtype)
    # where, not a product: past the episode's end the window may hold other data (even NaN)
    ret = torch.where(alive, reward * discounts, torch.zeros((), dtype=reward.dtype)).sum(-1, keepdim=True)
    steps = alive.long().sum(-1, keepdim=True)
    last_terminated = terminated.gather(-1, steps - 1)
    return ret, steps, last_terminated


def bootstrap_discount(steps: Tensor, terminated: Tensor, gamma: float) -> Tensor:
    """``gamma^steps · (1 − terminated)``: the weight of the bootstrap value in an n-step target."""
    return (gamma ** steps.to(torch.get_default_dtype())) * (~terminated).to(torch.get_default_dtype())
