"""Twin critics as one ``baddbmm`` per layer (our fused path) against two ``nn.Linear`` stacks.

The fused update and LEAST's value hook run both critics of TD3 and SAC at once: each layer's two
weights are stacked and applied with one batched matmul (``torchrl_least.modules._fused``). A
hand-written loop applies each critic's ``nn.Linear`` layers in turn (one ``addmm`` per layer
and critic). This times the two forms on the same weights and inputs, alternating, on one
thread: the forward at the hook's batch (1), the forward at the update's batch (256), the
forward plus backward of the critic loss at batch 256 (what the critic step spends in the
networks; Adam and the target are outside both forms), and one network alone through the
batched form (N = 1, as our fused actor and the actor loss' single critic run) against its
``nn.Linear`` stack. Both forms compute the same numbers
(``tests/test_benchmarks.py``), so the table says only which one this CPU runs faster.

    .venv/bin/python benchmarks/layer_forms.py --repeats 7
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

import throughput  # a sibling script (this folder): the CPU model name
import torch
from torch import nn
from torch.nn import functional as F

from torchrl_least.modules._fused import _apply_layers, _layer_views

OBS_DIM, ACT_DIM, HIDDEN = 17, 6, 256  # HalfCheetah-v5, the recipes' 256-256 critics


def twin_critics(seed: int = 0, hidden: int = HIDDEN, count: int = 2) -> list[nn.Sequential]:
    """``count`` ReLU MLP critics of (observation, action), initialised as ``nn.Linear`` does."""
    torch.manual_seed(seed)
    return [nn.Sequential(nn.Linear(OBS_DIM + ACT_DIM, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                          nn.Linear(hidden, 1)) for _ in range(count)]


def stacked_parameters(critics: list[nn.Sequential]) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per ``nn.Linear``, ``(weight, bias)`` stacked over the critics as leaf tensors that take gradients."""
    linears = [[layer for layer in critic if isinstance(layer, nn.Linear)] for critic in critics]
    return [(torch.stack([layer.weight for layer in layers]).detach().requires_grad_(),
             torch.stack([layer.bias for layer in layers]).detach().requires_grad_()) for layers in zip(*linears)]


def fused_forward(stacked: list[tuple[torch.Tensor, torch.Tensor]]) -> Callable[[torch.Tensor], torch.Tensor]:
    """``x (B, in) -> (N, B, 1)`` through our fused path's layer views: one ``baddbmm`` per layer."""
    plan: list = []
    for weight, bias in stacked:
        plan += [(weight, bias), nn.ReLU()]
    plan = plan[:-1]  # no activation after the output layer

    def forward(x: torch.Tensor) -> torch.Tensor:
        return _apply_layers(x.unsqueeze(0).expand(len(stacked[0][0]), -1, -1), _layer_views(plan, stacked=True))

    return forward


def split_forward(critics: list[nn.Sequential]) -> Callable[[torch.Tensor], torch.Tensor]:
    """``x (B, in) -> (N, B, 1)``, each critic's ``nn.Linear`` layers in turn, stacked at the end."""
    return lambda x: torch.stack([critic(x) for critic in critics])


def _loss_step(forward: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, target: torch.Tensor,
               parameters: list[torch.Tensor]) -> None:
    values = forward(x)
    loss = sum(F.mse_loss(value, target) for value in values)
    for parameter in parameters:
        parameter.grad = None
    loss.backward()


def time_alternating(candidates: dict[str, Callable[[], object]], calls: int, repeats: int) -> dict[str, float]:
    """Median µs per call of each candidate over ``repeats`` rounds, the order reversed every other round."""
    runs: dict[str, list[float]] = {name: [] for name in candidates}
    items = list(candidates.items())
    for round_index in range(repeats + 1):  # round 0 warms every candidate up and is dropped
        for name, fn in items if round_index % 2 == 0 else items[::-1]:
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            if round_index:
                runs[name].append((time.perf_counter() - start) / calls * 1e6)
    return {name: statistics.median(times) for name, times in runs.items()}


def measure(repeats: int, batch: int = 256) -> list[tuple[str, float, float]]:
    """``(what, fused µs, split µs)`` for the four workloads."""
    critics = twin_critics()
    stacked = stacked_parameters(critics)
    fused, split = fused_forward(stacked), split_forward(critics)
    fused_params = [tensor for pair in stacked for tensor in pair]
    split_params = [parameter for critic in critics for parameter in critic.parameters()]
    generator = torch.Generator().manual_seed(1)
    x_one = torch.randn(1, OBS_DIM + ACT_DIM, generator=generator)
    x_batch = torch.randn(batch, OBS_DIM + ACT_DIM, generator=generator)
    target = torch.randn(batch, 1, generator=generator)
    rows = []
    with torch.no_grad():
        for label, x, calls in (("forward, batch 1 (the hook)", x_one, 2000),
                                (f"forward, batch {batch}", x_batch, 200)):
            timing = time_alternating({"fused": lambda x=x: fused(x), "split": lambda x=x: split(x)}, calls, repeats)
            rows.append((label, timing["fused"], timing["split"]))
    timing = time_alternating({"fused": lambda: _loss_step(fused, x_batch, target, fused_params),
                               "split": lambda: _loss_step(split, x_batch, target, split_params)}, 100, repeats)
    rows.append((f"forward + backward of the critic loss, batch {batch}", timing["fused"], timing["split"]))
    # one network through the batched form (N = 1), as the fused actor and the actor loss' first critic run
    single = twin_critics(count=1)
    single_stacked = stacked_parameters(single)
    single_fused, single_split = fused_forward(single_stacked), split_forward(single)
    timing = time_alternating(
        {"fused": lambda: _loss_step(single_fused, x_batch, target, [t for pair in single_stacked for t in pair]),
         "split": lambda: _loss_step(single_split, x_batch, target, list(single[0].parameters()))}, 100, repeats)
    rows.append((f"one network (N = 1): forward + backward, batch {batch}", timing["fused"], timing["split"]))
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=7, help="timed rounds per workload (median)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the recipes' default: 1)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    torch.set_num_threads(args.threads)

    print(f"{throughput.cpu_model()}, {platform.machine()}, torch {torch.__version__}, {args.threads} thread(s), "
          f"twin 256-256 critics, median of {args.repeats} alternating rounds\n")
    print("| µs per call | fused (one baddbmm per layer) | two nn.Linear stacks | fused / split |")
    print("|---|---|---|---|")
    for label, fused_us, split_us in measure(args.repeats):
        print(f"| {label} | {fused_us:.1f} | {split_us:.1f} | {fused_us / split_us:.2f} |")


if __name__ == "__main__":
    main()
