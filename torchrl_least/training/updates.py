"""The update step's tools: Adam, the fused losses, the foreach target update, bf16 autocast, torch.compile.

None of them changes what a recipe computes except where documented (``optim.fused_adam``,
``optim.precision=bf16``, ``compile.*``); ``benchmarks/README.md`` measures each.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torchrl.objectives import LossModule, SoftUpdate

__all__ = [
    "Bf16Loss",
    "ForeachSoftUpdate",
    "bf16_unsupported",
    "make_adam",
    "make_fused_loss",
    "maybe_compile",
]

log = logging.getLogger("torchrl_least.training")


def make_adam(params, lr: float, cfg: DictConfig) -> torch.optim.Adam:
    """Adam on ``params`` (a parameter TensorDict or an iterable) with ``cfg.optim``'s eps and decay.

    ``optim.fused_adam`` picks PyTorch's fused kernel (one pass over all parameters, on CPU and
    CUDA): the same update rule as the default, at ~2× less time per step on the recipes' networks.
    """
    if hasattr(params, "flatten_keys"):
        params = list(params.flatten_keys().values())
    return torch.optim.Adam(
        params, lr=lr, weight_decay=cfg.optim.weight_decay, eps=cfg.optim.adam_eps,
        fused=bool(cfg.optim.get("fused_adam", False)) or None,
    )


def make_fused_loss(cfg: DictConfig, loss_module: LossModule):
    """What the update step calls: ``loss_module`` itself, or its fused view (``optim.fused_loss``),
    wrapped in :class:`Bf16Loss` when ``optim.precision=bf16``.

    ``auto`` fuses when the networks allow it (the recipes' MLPs, DroQ's dropout and layer norm
    included) and logs which path runs; ``true`` raises if they do not; ``false`` keeps TorchRL's loss.
    Both paths compute the same losses (:mod:`torchrl_least.training.fused_losses`).
    """
    from torchrl_least.training.fused_losses import fusable, fuse_loss

    mode = cfg.optim.get("fused_loss", False)
    loss = loss_module
    if mode is not False:
        reason = fusable(loss_module)
        if reason is None:
            log.info("update step: fused %s", type(loss_module).__name__)
            loss = fuse_loss(loss_module)
        elif mode is True:
            raise ValueError(f"optim.fused_loss=true, but {type(loss_module).__name__} cannot be fused: {reason}")
        else:
            log.info("update step: TorchRL's %s (not fused: %s)", type(loss_module).__name__, reason)
    if cfg.optim.get("precision", "fp32") == "bf16":
        log.info("update step: bf16 autocast for the networks' matmuls (fp32 weights, optimiser and losses)")
        loss = Bf16Loss(loss, torch.device(cfg.device).type)
    return loss


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate`` as one foreach ``lerp_`` over every target tensor: the same update, fewer dispatches.

    ``SoftUpdate.step`` goes through a tensordict ``lerp_`` per network and checks every target
    leaf; on the recipes' 256-256 TD3 networks that is ~220 µs per step on this CPU against
    ~60 µs for one ``torch._foreach_lerp_`` over the same tensors (``benchmarks/README.md``). The
    leaves are gathered once: optimisers and ``load_state_dict`` write into them in place.
    State, checks and arguments are ``SoftUpdate``'s.

    Build it once the loss module is on its device: the tensors are gathered at the first step.

    Examples:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import MLP, ValueOperator
        >>> from torchrl.objectives import DDPGLoss
        >>> actor = TensorDictModule(MLP(in_features=3, out_features=2, num_cells=[8]), ["observation"], ["action"])
        >>> critic = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[8]), in_keys=["observation", "action"])
        >>> updater = ForeachSoftUpdate(DDPGLoss(actor, critic), eps=0.995)
        >>> updater.step()
    """

    _pairs: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before calling step()")
        for name in self._target_names:  # as SoftUpdate: lets the loss copy lazily initialised sources in
            getattr(self.loss_module, name)
        if self._pairs is None:
            targets, sources = [], []
            for key, source in self._sources.items():
                target = self._targets.get(f"target_{key}")
                for leaf in source.keys(True, True):
                    if target[leaf].requires_grad:
                        raise RuntimeError("the target parameter is part of a graph.")
                    sources.append(source[leaf].data)
                    targets.append(target[leaf].data)
            self._pairs = (targets, sources)
        targets, sources = self._pairs
        torch._foreach_lerp_(targets, sources, 1 - self.eps)


def bf16_unsupported(device: torch.device | str) -> str | None:
    """Why ``device`` cannot run ``optim.precision=bf16`` fast, or ``None`` when it can.

    A CPU without AVX512-BF16 or AMX would emulate every bf16 matmul, slower than fp32.
    """
    device = torch.device(device)
    if device.type == "cuda":
        return None if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "this GPU has no bf16 support"
    if device.type == "cpu":
        # private helpers, but the only ones torch has; an older torch without them is refused
        native = [getattr(torch.cpu, name, lambda: False)() for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
        return None if any(native) else "this CPU has neither AVX512-BF16 nor AMX, so bf16 matmuls would be emulated"
    return f"bf16 autocast is only supported here on cpu and cuda, not {device.type}"


class Bf16Loss:
    """A view of a loss module whose calls run under bf16 autocast, returning fp32 losses.

    The networks' matmuls run in bf16 (``torch.autocast``); the weights, the optimiser state and
    every returned tensor stay fp32, so the optimiser and the logged losses see fp32 values. The
    fused forwards cast each network's output back to fp32 (:mod:`torchrl_least.modules._fused`),
    so with ``optim.fused_loss`` the loss arithmetic itself is fp32 too.
    """

    def __init__(self, loss, device_type: str) -> None:
        self.loss = loss
        self.device_type = device_type

    def _run(self, method, *args, **kwargs):
        with torch.autocast(self.device_type, dtype=torch.bfloat16):
            out = method(*args, **kwargs)
        return _to_fp32(out)

    def __call__(self, *args, **kwargs):
        return self._run(self.loss, *args, **kwargs)

    def __getattr__(self, name: str):
        attr = getattr(self.loss, name)
        if name.startswith("_") or not callable(attr) or isinstance(attr, torch.nn.Module):
            return attr
        return functools.partial(self._run, attr)


def _to_fp32(out):
    if isinstance(out, torch.Tensor):
        return out.float() if out.dtype in (torch.bfloat16, torch.float16) else out
    if isinstance(out, TensorDictBase):
        return out.apply(_to_fp32)
    if isinstance(out, tuple):
        items = [_to_fp32(item) for item in out]
        return type(out)(*items) if hasattr(out, "_fields") else tuple(items)
    return out


def maybe_compile(update: Callable, cfg: DictConfig) -> Callable:
    """``torch.compile`` and / or CUDA-graph the update step, as ``cfg.compile`` asks (the SOTA recipes' logic).

    A compiled step may run as a CUDA graph ("reduce-overhead", or ``compile.cudagraphs``), whose
    outputs are overwritten by the next replay: the wrapper marks each step and returns a copy.

    Args:
        update: the update function (``sampled tensordict, ... -> loss tensordict``).
        cfg: the resolved config.
    """
    if not (cfg.compile.compile or cfg.compile.cudagraphs):
        return update
    compiled = update
    if cfg.compile.compile:
        mode = cfg.compile.compile_mode or ("default" if cfg.compile.cudagraphs else "reduce-overhead")
        compiled = torch.compile(compiled, mode=mode)
    if cfg.compile.cudagraphs:
        from tensordict.nn import CudaGraphModule

        compiled = CudaGraphModule(compiled, in_keys=[], out_keys=[], warmup=5)

    def step(*args, **kwargs):
        torch.compiler.cudagraph_mark_step_begin()
        return compiled(*args, **kwargs).clone()

    return step
