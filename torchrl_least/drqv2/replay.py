"""A replay buffer that stores each frame once (uint8) and rebuilds frame stacks and n-step targets when sampling.

Stored naively, a DrQ-v2 transition holds two stacks of 3 RGB frames (``2 × 9 × 84 × 84`` bytes,
127 kB): 1e6 transitions would take 127 GB. Like DrQ-v2's episode buffer, this one keeps one row
per *observation* with only its newest frame (21 kB, 21 GB for 1e6) and reassembles
``(pixels, action, n-step reward, next pixels)`` at sampling time.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import LazyTensorStorage

from torchrl_least.drqv2.networks import ACTION_KEY, PIXELS_KEY
from torchrl_least.drqv2.returns import n_step_return

__all__ = ["FrameStackReplayBuffer"]

_MAX_DRAWS = 100


class FrameStackReplayBuffer:
    """Uniform replay of n-step, frame-stacked transitions from a stream of single frames.

    Layout. Each collected transition ``t`` becomes a row holding the newest frame of its
    observation ``o_t``, the action ``a_t``, the reward, ``terminated`` and ``done`` of the step
    after it, its step in the episode and an episode id. An episode that ends (terminated,
    time-limit truncated or cut by LEAST) gets one more row for its final observation, which starts
    no transition. Rows are written in collection order into a circular
    :class:`~torchrl.data.LazyTensorStorage` (uint8 frames), so an episode's rows are contiguous.

    Sampling. A row ``k`` is drawn uniformly among the stored rows that start a transition whose
    whole window is still stored (drawn again otherwise). Its observation is the stack of the
    frames of rows ``k − S + 1 … k``, repeating the episode's first frame before the start, as
    TorchRL's ``CatFrames`` (and DrQ-v2's ``FrameStackWrapper``) do at reset. The n-step window is
    :func:`~torchrl_least.drqv2.returns.n_step_return` over the transitions ``k … k + n − 1``, cut
    at the episode's end; the next observation is the stack at row ``k + m``.

    The batch has TorchRL's usual keys: ``pixels``, ``action``, ``("next", "pixels")``,
    ``("next", "reward")`` (the discounted n-step reward), ``("next", "terminated")``,
    ``("next", "done")`` and ``steps_to_next_obs`` (``m``), so the target is
    ``R + γ^m (1 − terminated) V(next)``.

    Only one env: rows must arrive in time order, one episode after the other.

    Args:
        capacity: rows kept (transitions plus one final row per episode).
        frame_stack: ``S``, frames per observation.
        n_step: ``n`` of the returns.
        gamma: per-step discount of the n-step reward.
        batch_size: default batch size of :meth:`sample`.
        device: where the storage lives and batches are returned.
        pixels_key, action_key: keys of the collected batches.
        step_count_key: the ``StepCounter`` key (step of the observation within its episode).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rb = FrameStackReplayBuffer(100, frame_stack=3, n_step=3, gamma=0.99, batch_size=4)
        >>> T = 6
        >>> frames = torch.arange(T + 1, dtype=torch.uint8).view(-1, 1, 1, 1).expand(-1, 3, 2, 2)
        >>> stack = lambda i: torch.cat([frames[max(j, 0)] for j in (i - 2, i - 1, i)])
        >>> batch = TensorDict({
        ...     "pixels": torch.stack([stack(t) for t in range(T)]), "action": torch.zeros(T, 1),
        ...     "step_count": torch.arange(T).view(T, 1),
        ...     "next": {"pixels": torch.stack([stack(t + 1) for t in range(T)]), "reward": torch.ones(T, 1),
        ...              "terminated": torch.zeros(T, 1, dtype=torch.bool),
        ...              "done": (torch.arange(T) == T - 1).view(T, 1)},
        ... }, batch_size=[T])
        >>> rb.extend(batch)
        >>> len(rb), rb.sample()["pixels"].shape
        (7, torch.Size([4, 9, 2, 2]))
    """

    def __init__(
        self,
        capacity: int,
        *,
        frame_stack: int = 3,
        n_step: int = 3,
        gamma: float = 0.99,
        batch_size: int = 256,
        device: torch.device | str = "cpu",
        pixels_key: NestedKey = PIXELS_KEY,
        action_key: NestedKey = ACTION_KEY,
        step_count_key: NestedKey = "step_count",
    ) -> None:
        for name, value, minimum in (
            ("capacity", capacity, 2), ("frame_stack", frame_stack, 1), ("n_step", n_step, 1),
            ("batch_size", batch_size, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        self.capacity = capacity
        self.frame_stack = frame_stack
        self.n_step = n_step
        self.gamma = float(gamma)
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.pixels_key = pixels_key
        self.action_key = action_key
        self.step_count_key = step_count_key
        self.storage = LazyTensorStorage(capacity, device=self.device)
        self._cursor = 0  # next row to write
        self._size = 0  # rows written, up to capacity
        self._last_episode = -1  # id of the episode the last written row belongs to

    def __len__(self) -> int:
        """Rows stored (observations: transitions plus the final observation of each finished episode)."""
        return self._size

    # -- writing ------------------------------------------------------------------------------
    def extend(self, batch: TensorDictBase) -> None:
        """Appends a collector batch of one env, ``(T,)`` or ``(1, T)``, in time order."""
        if batch.batch_dims == 2 and batch.batch_size[0] == 1:
            batch = batch[0]
        if batch.batch_dims != 1:
            raise ValueError(
                f"FrameStackReplayBuffer takes the batches of one env, (T,) or (1, T), got {tuple(batch.batch_size)}"
            )
        num = batch.batch_size[0]
        pixels = batch[self.pixels_key]
        channels = pixels.shape[-3] // self.frame_stack
        if channels * self.frame_stack != pixels.shape[-3]:
            raise ValueError(f"pixels have {pixels.shape[-3]} channels, not a multiple of frame_stack={self.frame_stack}")
        step = batch[self.step_count_key].reshape(num).long()
        done = batch["next", "done"].reshape(num).bool()
        terminated = batch["next", "terminated"].reshape(num).bool()
        done = done | terminated
        # A step-0 observation opens a new episode; any other continues the last one.
        episode = self._last_episode + (step == 0).long().cumsum(0)
        # Transition t goes to row t + (episodes finished before t); a final row follows each done.
        finished_before = done.long().cumsum(0) - done.long()
        trans_rows = torch.arange(num) + finished_before
        final_rows = trans_rows[done] + 1
        rows = num + int(done.sum())
        if rows > self.capacity:
            raise ValueError(f"a batch of {rows} rows does not fit a capacity of {self.capacity}")

        frame = torch.zeros(rows, channels, *pixels.shape[-2:], dtype=pixels.dtype)
        frame[trans_rows] = pixels[:, -channels:].cpu()
        frame[final_rows] = batch["next", self.pixels_key][done][:, -channels:].cpu()
        action = batch[self.action_key].detach().cpu()
        actions = torch.zeros(rows, *action.shape[1:], dtype=action.dtype)
        actions[trans_rows] = action
        reward = batch["next", "reward"].reshape(num).float()
        data = TensorDict(
            {
                "frame": frame,
                "action": actions,
                "reward": _scatter(rows, trans_rows, reward.cpu(), 0.0),
                "terminated": _scatter(rows, trans_rows, terminated.cpu(), False),
                "done": _scatter(rows, trans_rows, done.cpu(), False),
                "transition": _scatter(rows, trans_rows, torch.ones(num, dtype=torch.bool), False),
                "step": _scatter(rows, final_rows, step[done].cpu() + 1, 0, base=(trans_rows, step.cpu())),
                "episode": _scatter(rows, final_rows, episode[done], 0, base=(trans_rows, episode)),
            },
            batch_size=[rows],
        )
        positions = (self._cursor + torch.arange(rows)) % self.capacity
        self.storage.set(positions, data.to(self.device))
        self._cursor = (self._cursor + rows) % self.capacity
        self._size = min(self._size + rows, self.capacity)
        self._last_episode = int(episode[-1])

    # -- reading ------------------------------------------------------------------------------
    def _meta(self, key: str) -> Tensor:
        return self.storage._storage.get(key)

    def _windows(self, index: Tensor) -> dict[str, Tensor]:
        """For rows ``index``: validity, the n-step window's return and the rows of both frame stacks."""
        cap, n, stack = self.capacity, self.n_step, self.frame_stack
        device = index.device
        episode, step = self._meta("episode"), self._meta("step")
        size = self._size  # rows [0, size) hold data (all of them once the buffer is full)
        ep0, step0 = episode[index], step[index]
        window = (index.unsqueeze(-1) + torch.arange(n, device=device)) % cap
        ret, steps, terminated = n_step_return(
            self._meta("reward")[window], self._meta("terminated")[window], self._meta("done")[window], self.gamma
        )
        steps = steps.squeeze(-1)
        # Rows are written in order and overwritten oldest first: if the window's first and last
        # rows still hold this episode at the expected steps, every row between them does too.
        boot = (index + steps) % cap
        lookback = torch.clamp(step0, max=stack - 1)
        first = (index - lookback) % cap
        valid = (index < size) & self._meta("transition")[index]
        valid &= (boot < size) & (episode[boot] == ep0) & (step[boot] == step0 + steps)
        valid &= (first < size) & (episode[first] == ep0) & (step[first] == step0 - lookback)
        offsets = torch.arange(stack - 1, -1, -1, device=device)  # oldest frame first, as CatFrames

        def stack_rows(rows: Tensor) -> Tensor:
            back = torch.minimum(offsets, step[rows].unsqueeze(-1))
            return (rows.unsqueeze(-1) - back) % cap

        return {
            "valid": valid,
            "reward": ret,
            "steps": steps.unsqueeze(-1),
            "terminated": terminated,
            "obs_rows": stack_rows(index),
            "next_rows": stack_rows(boot),
            "done": self._meta("done")[(index + steps - 1) % cap].unsqueeze(-1),
        }

    def _draw(self, batch_size: int) -> Tensor:
        """``batch_size`` rows that start a fully stored transition, uniformly (rejection sampling)."""
        index = torch.randint(0, self._size, (batch_size,), device=self.device)
        for _ in range(_MAX_DRAWS):
            invalid = ~self._windows(index)["valid"]
            if not invalid.any():
                return index
            index[invalid] = torch.randint(0, self._size, (int(invalid.sum()),), device=self.device)
        raise RuntimeError(
            f"FrameStackReplayBuffer: no complete transition found in {_MAX_DRAWS} draws among "
            f"{self._size} rows; collect more frames before sampling"
        )

    def transitions(self, index: Tensor) -> TensorDict:
        """The transitions starting at storage rows ``index`` (which must be valid, see :meth:`valid_rows`)."""
        index = index.to(self.device)
        win = self._windows(index)
        if not win["valid"].all():
            raise ValueError(f"rows {index[~win['valid']].tolist()} start no fully stored transition")
        frames = self._meta("frame")
        size = index.shape[0]

        def pixels(rows: Tensor) -> Tensor:
            stacked = frames[rows]  # (B, S, C, H, W)
            return stacked.reshape(size, -1, *stacked.shape[-2:])

        return TensorDict(
            {
                self.pixels_key: pixels(win["obs_rows"]),
                self.action_key: self._meta("action")[index],
                "steps_to_next_obs": win["steps"],
                "next": {
                    self.pixels_key: pixels(win["next_rows"]),
                    "reward": win["reward"],
                    "terminated": win["terminated"],
                    "done": win["done"],
                },
            },
            batch_size=[size],
            device=self.device,
        )

    def valid_rows(self) -> Tensor:
        """Every stored row that starts a fully stored transition (for tests and diagnostics)."""
        index = torch.arange(self._size, device=self.device)
        return index[self._windows(index)["valid"]]

    def sample(self, batch_size: int | None = None) -> TensorDict:
        """A uniform batch of n-step, frame-stacked transitions."""
        if self._size == 0:
            raise RuntimeError("FrameStackReplayBuffer: sample() on an empty buffer")
        return self.transitions(self._draw(batch_size or self.batch_size))

    # -- checkpointing --------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "storage": self.storage.state_dict(),
            "cursor": self._cursor,
            "size": self._size,
            "last_episode": self._last_episode,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.storage.load_state_dict(state["storage"])
        self._cursor = int(state["cursor"])
        self._size = int(state["size"])
        self._last_episode = int(state["last_episode"])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(rows={self._size}/{self.capacity}, frame_stack={self.frame_stack}, "
            f"n_step={self.n_step}, gamma={self.gamma}, device={self.device})"
        )


def _scatter(rows: int, index: Tensor, values: Tensor, fill, base: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """A ``(rows,)`` tensor filled with ``fill``, ``base`` scattered first, then ``values`` at ``index``."""
    dtype = values.dtype if base is None else base[1].dtype
    out = torch.full((rows,), fill, dtype=dtype)
    if base is not None:
        out[base[0]] = base[1]
    out[index] = values.to(dtype)
    return out
