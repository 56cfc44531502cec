"""The runtime state of a run's envs and collector, so that a resume continues it bit for bit.

TorchRL's collectors do not save their envs' runtime state ("not generally serializable"): a
resumed run starts new episodes, and its reruns differ from the uninterrupted run from the first
frame after the checkpoint. For the envs the recipes build from gymnasium MuJoCo tasks (the
MuJoCo ``-v5`` presets, the dead-end mazes, any gymnasium MuJoCo id), one env, or several in a
``SerialEnv``, this module saves what the next step depends on:

- every MuJoCo ``MjData``'s integration state (``mjSTATE_INTEGRATION``: positions, velocities,
  actuator state, controls, warm start, time), for the task and any MuJoCo env it holds (the
  maze's point);
- the plain attributes of every gymnasium layer: time-limit counters, the maze's goal and
  reset cell, the ``np.random.Generator`` its next reset draws from;
- the collector's carrier, the tensordict the next step acts on (observation, step count, the
  episode's running return, LEAST's flags);
- the metric windows not yet logged (:class:`~torchrl_least.training.BatchMetrics`,
  :class:`~torchrl_least.training.LossMeter`), so that the first log after a resume is the same.

Other envs (dm_control, ``ParallelEnv``, whose sub-envs live in other processes) are not
captured: their resumed runs start new episodes, seeded from ``(seed, frames)``, as before, and
the run logs that it does so.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Iterator
from typing import Any

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, GymWrapper, SerialEnv, TransformedEnv

__all__ = ["RuntimeState", "capturable_gym_envs", "get_gym_state", "set_gym_state"]

log = logging.getLogger("torchrl_least.training")

_PLAIN = (bool, int, float, str, type(None), np.ndarray, np.random.Generator, np.generic)
_SKIPPED = {"_cached_spec", "_saved_kwargs", "spec", "_np_random_seed", "_previous_data"}


def capturable_gym_envs(env: EnvBase) -> list | None:
    """The gymnasium envs under ``env`` whose state this module can save, or ``None`` if some are out of reach.

    ``env`` is a recipe's env: a ``TransformedEnv`` over a ``GymWrapper`` (``GymEnv``), or over a
    ``SerialEnv`` of those. A ``ParallelEnv`` (its envs are in worker processes) or a non-gymnasium
    library gives ``None``.
    """
    base = env.base_env if isinstance(env, TransformedEnv) else env
    if isinstance(base, SerialEnv):
        if not base.is_closed and getattr(base, "_envs", None):
            found = [capturable_gym_envs(sub) for sub in base._envs]
            return None if any(item is None for item in found) else [gym for item in found for gym in item]
        return None
    if isinstance(base, GymWrapper):
        gym_env = base._env
        return [gym_env] if any(True for _ in _mujoco_data(gym_env)) else None
    return None


def _layers(gym_env) -> Iterator[Any]:
    """Every gymnasium layer of ``gym_env``, wrappers first, then any env an env holds (the maze's point)."""
    seen, stack = set(), [gym_env]
    while stack:
        layer = stack.pop(0)
        if id(layer) in seen:
            continue
        seen.add(id(layer))
        yield layer
        for value in vars(layer).values():
            if _is_gym_env(value):
                stack.append(value)


def _is_gym_env(value) -> bool:
    import gymnasium

    return isinstance(value, gymnasium.Env)


def _mujoco_data(gym_env) -> Iterator[tuple[Any, Any]]:
    import mujoco

    for layer in _layers(gym_env):
        data, model = vars(layer).get("data"), vars(layer).get("model")
        if isinstance(data, mujoco.MjData) and isinstance(model, mujoco.MjModel):
            yield model, data


def get_gym_state(gym_env) -> dict[str, Any]:
    """What one gymnasium env's next step and reset depend on (see the module's docstring)."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    physics = []
    for model, data in _mujoco_data(gym_env):
        state = np.empty(mujoco.mj_stateSize(model, spec), dtype=np.float64)
        mujoco.mj_getState(model, data, state, spec)
        physics.append(state)
    layers = [
        {name: copy.deepcopy(value) for name, value in vars(layer).items()
         if name not in _SKIPPED and isinstance(value, _PLAIN)}
        for layer in _layers(gym_env)
    ]
    return {"physics": physics, "layers": layers}


def set_gym_state(gym_env, state: dict[str, Any]) -> None:
    """Restores what :func:`get_gym_state` returned into an env built the same way."""
    import mujoco

    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    pairs = list(_mujoco_data(gym_env))
    layers = list(_layers(gym_env))
    if len(pairs) != len(state["physics"]) or len(layers) != len(state["layers"]):
        raise ValueError("resume: the saved env state does not fit this env (was env.* changed?)")
    for (model, data), saved in zip(pairs, state["physics"], strict=True):
        mujoco.mj_setState(model, data, np.asarray(saved, dtype=np.float64), spec)
        mujoco.mj_forward(model, data)  # the derived quantities (positions of bodies, contacts) of that state
    for layer, attributes in zip(layers, state["layers"], strict=True):
        for name, value in attributes.items():
            setattr(layer, name, copy.deepcopy(value))


class RuntimeState:
    """The training and evaluation envs' runtime state and the collector's carrier, for checkpoints.

    ``state_dict()`` is ``None`` when some env is out of reach (:func:`capturable_gym_envs`);
    a resume then starts new episodes, and :meth:`load_state_dict` says so.

    Args:
        collector: the run's collector (its carrier is the next step's input).
        train_env: the env the collector steps.
        eval_env: the evaluation env (its next reset's random state), or ``None``.
        meters: ``name -> object with state_dict() / load_state_dict()``: the metric windows.
    """

    def __init__(self, collector, train_env: EnvBase, eval_env: EnvBase | None = None,
                 meters: dict[str, Any] | None = None) -> None:
        self.collector = collector
        self.meters = dict(meters or {})
        self.train_envs = capturable_gym_envs(train_env)
        self.eval_envs = capturable_gym_envs(eval_env) if eval_env is not None else []

    @property
    def capturable(self) -> bool:
        return self.train_envs is not None and self.eval_envs is not None

    def state_dict(self) -> dict[str, Any] | None:
        carrier = getattr(self.collector, "_carrier", None)
        if not self.capturable or not isinstance(carrier, TensorDictBase):
            return None
        return {
            "train": [get_gym_state(env) for env in self.train_envs],
            "eval": [get_gym_state(env) for env in self.eval_envs],
            "carrier": carrier.clone().cpu(),
            "meters": {name: meter.state_dict() for name, meter in self.meters.items()},
        }

    def load_state_dict(self, state: dict[str, Any] | None) -> bool:
        """Restores a saved runtime state; returns whether it could (``False``: new episodes)."""
        if state is None or not self.capturable:
            log.info("resume: the envs' runtime state is not saved for this env; the resumed run starts new episodes")
            return False
        if len(state["train"]) != len(self.train_envs) or len(state["eval"]) != len(self.eval_envs):
            raise ValueError("resume: the checkpoint's envs do not match this run's (was collector.num_envs changed?)")
        for env, saved in zip(self.train_envs, state["train"], strict=True):
            set_gym_state(env, saved)
        for env, saved in zip(self.eval_envs, state["eval"], strict=True):
            set_gym_state(env, saved)
        # The carrier after a step holds more than a fresh reset's (the policy's and LEAST's
        # entries): take it whole, as the collector does after each step.
        carrier = self.collector._carrier
        restored = state["carrier"].clone()
        if carrier.device is None:
            restored.clear_device_()
        else:
            restored = restored.to(carrier.device)
        self.collector._carrier = restored
        for name, meter in self.meters.items():
            meter.load_state_dict(state["meters"][name])
        return True

