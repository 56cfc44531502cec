"""DeepMind Control from pixels as DrQ-v2 sees it, as a TorchRL env; and the OpenGL setup it needs.

Nothing here touches ``MUJOCO_GL`` at import: :func:`setup_rendering` does, and must run before
``dm_control`` is first imported (it reads the variable once). The recipe calls it first thing.
"""

from __future__ import annotations

import os
import sys

import torch
from torchrl.envs import (
    CatFrames,
    Compose,
    DMControlWrapper,
    DoubleToFloat,
    InitTracker,
    PermuteTransform,
    RewardSum,
    StepCounter,
    TransformedEnv,
)

from torchrl_least.drqv2.networks import PIXELS_KEY

__all__ = ["ActionRepeat", "make_dmc_env", "setup_rendering"]

_GL_HELP = (
    "DeepMind Control from pixels needs an OpenGL backend for MuJoCo: MUJOCO_GL=egl (a GPU driver, or "
    "Mesa's software EGL: apt install libegl1 libgl1-mesa-dri), MUJOCO_GL=osmesa (apt install "
    "libosmesa6; also set PYOPENGL_PLATFORM=osmesa) or MUJOCO_GL=glfw (needs a display)."
)


def setup_rendering(backend: str = "egl") -> str:
    """Selects MuJoCo's OpenGL backend (``MUJOCO_GL``) and checks that it renders; returns the backend.

    A ``MUJOCO_GL`` already set in the environment wins over ``backend``. Call this before
    anything imports ``dm_control``: its renderer reads ``MUJOCO_GL`` once, at import.

    Raises:
        RuntimeError: naming the backend and how to install one, when no frame can be rendered.
    """
    chosen = os.environ.get("MUJOCO_GL") or backend
    if "dm_control._render" in sys.modules:
        # dm_control already picked its renderer; changing the variable now would change nothing.
        chosen = os.environ.get("MUJOCO_GL", chosen)
    else:
        os.environ["MUJOCO_GL"] = chosen
    try:
        from dm_control import suite

        physics = suite.load("cartpole", "balance", task_kwargs={"random": 0}).physics
        physics.render(height=8, width=8, camera_id=0)
    except Exception as err:  # the backends fail with ImportError, RuntimeError, mujoco.FatalError...
        raise RuntimeError(f"MuJoCo cannot render with MUJOCO_GL={chosen!r}: {type(err).__name__}: {err}. {_GL_HELP}") from err
    return chosen


class ActionRepeat:
    """A ``dm_env`` wrapper repeating each action ``num_repeats`` times, summing the rewards (DrQ-v2's ``ActionRepeatWrapper``).

    It sits *under* the pixel wrapper so that only the last physics step of an action is
    rendered: TorchRL's ``frame_skip`` repeats the step of the wrapped env, pixel wrapper
    included, which renders (the dominant cost on a CPU) every repeated frame.
    """

    def __init__(self, env, num_repeats: int) -> None:
        if isinstance(num_repeats, bool) or not isinstance(num_repeats, int) or num_repeats < 1:
            raise ValueError(f"num_repeats must be an int >= 1, got {num_repeats!r}")
        self._env = env
        self._num_repeats = num_repeats

    def step(self, action):
        reward, discount = 0.0, 1.0
        for _ in range(self._num_repeats):
            time_step = self._env.step(action)
            reward += (time_step.reward or 0.0) * discount
            discount *= time_step.discount
            if time_step.last():
                break
        return time_step._replace(reward=reward, discount=discount)

    def reset(self):
        return self._env.reset()

    def observation_spec(self):
        return self._env.observation_spec()

    def action_spec(self):
        return self._env.action_spec()

    def reward_spec(self):
        return self._env.reward_spec()

    def discount_spec(self):
        return self._env.discount_spec()

    def __getattr__(self, name: str):
        # physics, task, close, ...: what the pixel wrapper and TorchRL's seeding reach through.
        return getattr(self._env, name)


def make_dmc_env(
    domain: str,
    task: str,
    *,
    action_repeat: int = 2,
    frame_stack: int = 3,
    image_size: int = 84,
    camera_id: int = 0,
    max_episode_steps: int = 500,
    seed: int | None = None,
    device: torch.device | str = "cpu",
) -> TransformedEnv:
    """One DMC task from pixels, DrQ-v2's way, as a TorchRL env.

    ``dm_control.suite`` task (reward not drawn in the image) → dm_control's ``action_scale``
    wrapper (every task's actions in ``[-1, 1]``, mapped onto its own bounds: quadruped's actuators
    span [-1, 1.1] and [-0.8, 0.8], and DrQ-v2's tanh actor and clipped target actions live in
    ±1, as in the official code) → :class:`ActionRepeat` → pixels
    only, ``image_size²`` from ``camera_id`` → TorchRL's ``DMControlWrapper`` (DMC's time limit
    becomes ``truncated``) → CHW uint8 → ``CatFrames(frame_stack)`` (channels oldest first, the
    first frame repeated at reset) → float32 actions and rewards → ``StepCounter(max_episode_steps)``
    (agent steps) → ``InitTracker`` → ``RewardSum``.

    :func:`setup_rendering` must have run before.
    """
    from dm_control import suite
    from dm_control.suite.wrappers import action_scale, pixels

    if (domain, task) not in suite.ALL_TASKS:
        raise ValueError(f"unknown DMC task {domain}-{task}")
    dm_env = suite.load(domain, task, task_kwargs={"random": seed}, visualize_reward=False)
    dm_env = action_scale.Wrapper(dm_env, minimum=-1.0, maximum=1.0)
    dm_env = ActionRepeat(dm_env, action_repeat)
    render_kwargs = {"height": image_size, "width": image_size, "camera_id": camera_id}
    dm_env = pixels.Wrapper(dm_env, pixels_only=True, render_kwargs=render_kwargs)
    env = DMControlWrapper(dm_env, device=device)
    return TransformedEnv(
        env,
        Compose(
            PermuteTransform((-1, -3, -2), in_keys=[PIXELS_KEY]),
            CatFrames(frame_stack, dim=-3, in_keys=[PIXELS_KEY]),
            DoubleToFloat(),
            StepCounter(max_episode_steps),
            InitTracker(),
            RewardSum(),
        ),
    )
