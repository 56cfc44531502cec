"""DrQ-v2 (Yarats et al., 2021) from TorchRL parts, for DeepMind Control from pixels, with LEAST.

The pieces: :class:`RandomShiftsAug` (augmentation), :func:`make_drqv2_modules` (encoder, actor,
twin critics), :class:`DrQv2Loss`, :class:`FrameStackReplayBuffer` (uint8 frames, n-step
sampling), :class:`LinearSchedule` (the exploration std), :func:`make_dmc_env` and
:func:`make_drqv2_value_hook` (LEAST on encoded pixels). The recipe is ``recipes/drq_least.py``.
Importing this package neither imports ``dm_control`` nor touches ``MUJOCO_GL``
(see :func:`setup_rendering`).
"""

from torchrl_least.drqv2.augmentation import RandomShiftsAug
from torchrl_least.drqv2.envs import ActionRepeat, make_dmc_env, setup_rendering
from torchrl_least.drqv2.hook import EncodedValueHook, make_drqv2_value_hook
from torchrl_least.drqv2.loss import DrQv2Loss, sample_clipped_action
from torchrl_least.drqv2.networks import Actor, Critic, Encoder, make_drqv2_modules
from torchrl_least.drqv2.presets import DMC_TASKS, DMCTask, dmc_task
from torchrl_least.drqv2.replay import FrameStackReplayBuffer
from torchrl_least.drqv2.returns import bootstrap_discount, n_step_return
from torchrl_least.drqv2.schedules import LinearSchedule

__all__ = [
    "DMC_TASKS",
    "ActionRepeat",
    "Actor",
    "Critic",
    "DMCTask",
    "DrQv2Loss",
    "EncodedValueHook",
    "Encoder",
    "FrameStackReplayBuffer",
    "LinearSchedule",
    "RandomShiftsAug",
    "bootstrap_discount",
    "dmc_task",
    "make_dmc_env",
    "make_drqv2_modules",
    "make_drqv2_value_hook",
    "n_step_return",
    "sample_clipped_action",
    "setup_rendering",
]
