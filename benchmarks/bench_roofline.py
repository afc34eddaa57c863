"""Where an ACT training step's time goes on this CPU, against what the CPU reaches on the
same shapes (a roofline per stage).

The step is split into four stages, each timed on its own (median of --iters):
  backbone fwd   ResNet18 on all cameras (bf16 autocast, channels-last)
  backbone bwd   its backward, from a fixed gradient on its output
  transformer    everything else, forward and backward (input projection, CVAE encoder,
                 encoder, decoder, head, loss), on the backbone's output held fixed
  optimizer      the fused AdamW step over all parameters

For the three compute stages, every matrix op the stage runs (convolutions, matmuls,
attention) is recorded with its shapes and dtypes, then replayed alone, best of
--replays, on fresh tensors of the same shapes: the sum of those times is what the stage
would take if each op ran at this CPU's speed for its own shape and nothing else cost
anything. The report gives, per stage, the FLOPs (torch's FlopCounterMode), the time,
the effective FLOP/s, the "alone" FLOP/s of its ops, and their ratio: the share of the
shape-bound peak the stage reaches. The rest of the time is elementwise work, memory
traffic and framework overhead. The optimizer has no matrix work: its figure is bytes
moved per second over the parameters, gradients and two moments.

Usage:
  python benchmarks/bench_roofline.py                                  # paper preset, 1 camera
  python benchmarks/bench_roofline.py --preset paper --set dec_layers=1 --threads 2
  python benchmarks/bench_roofline.py --preset cpu --iters 5
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_act_speed import machine_cpu_s  # noqa: E402

from alohakit.memory import keep_freed_memory  # noqa: E402
from alohakit.policies.act import act_loss, build_act  # noqa: E402
from alohakit.policies.config import make_config, parse_override  # noqa: E402

#: The matrix ops replayed alone: the ones whose speed a roofline is about.
MATRIX_OPS = {
    torch.ops.aten.convolution.default, torch.ops.aten.convolution_backward.default,
    torch.ops.aten.mm.default, torch.ops.aten.addmm.default, torch.ops.aten.bmm.default,
    torch.ops.aten.baddbmm.default,
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu.default,
    torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward.default,
}


class OpRecorder(TorchDispatchMode):
    """Records each matrix op call as (op, argument template), to replay it alone."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in MATRIX_OPS:
            self.calls.append((func, _template(args), _template(kwargs)))
        return func(*args, **kwargs)


def _template(value):
    """Tensors become (shape, stride, dtype) specs; everything else is kept."""
    if isinstance(value, torch.Tensor):
        return ("tensor", tuple(value.shape), tuple(value.stride()), value.dtype)
    if isinstance(value, (list, tuple)):
        return type(value)(_template(v) for v in value)
    if isinstance(value, dict):
        return {k: _template(v) for k, v in value.items()}
    return value


def _materialize(value):
    if isinstance(value, tuple) and value[:1] == ("tensor",):
        _, shape, stride, dtype = value
        return torch.empty_strided(shape, stride, dtype=dtype).normal_() if dtype.is_floating_point else \
            torch.zeros(shape, dtype=dtype).as_strided(shape, stride)
    if isinstance(value, (list, tuple)):
        return type(value)(_materialize(v) for v in value)
    if isinstance(value, dict):
        return {k: _materialize(v) for k, v in value.items()}
    return value


def replay_seconds(calls: list[tuple], replays: int) -> float:
    """Sum over the recorded calls of each one's best time alone (identical calls timed once)."""
    best: dict[str, float] = {}
    total = 0.0
    for func, args, kwargs in calls:
        key = repr((func, args, kwargs))
        if key not in best:
            a, kw = _materialize(args), _materialize(kwargs)
            func(*a, **kw)  # warm-up: oneDNN builds its primitive for the shape
            times = []
            for _ in range(replays):
                t = time.perf_counter()
                func(*a, **kw)
                times.append(time.perf_counter() - t)
            best[key] = min(times)
        total += best[key]
    return total


def median_seconds(prepare, run, iters: int) -> float:
    """Median time of ``run(prepare())``, ``prepare`` untimed (it builds a backward's graph)."""
    run(prepare())
    times = []
    for _ in range(iters):
        state = prepare()
        t = time.perf_counter()
        run(state)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


class FixedFeatures(torch.nn.Module):
    """Stands in for the backbone: returns its output computed once, so the transformer
    stage is measured without it."""

    def __init__(self, features: torch.Tensor) -> None:
        super().__init__()
        self.features_out = features

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.features_out


def stage_functions(model, cfg, batch, optimizer):
    """name -> (prepare, run): ``run(prepare())`` runs the stage once; only ``run`` is timed."""
    images = batch["images"].flatten(0, 1)
    autocast = torch.autocast("cpu", dtype=torch.bfloat16)
    backbone = model.backbone
    with autocast:
        features = backbone(images)
    grad = torch.randn_like(features)
    fixed = FixedFeatures(features.detach())

    def nothing():
        return None

    def backbone_fwd(_):
        with torch.no_grad(), autocast:
            backbone(images)

    def backbone_graph():
        with autocast:
            return backbone(images)

    def backbone_bwd(out):
        out.backward(grad)

    def transformer(_):
        model.backbone = fixed
        try:
            with autocast:
                loss, _ = act_loss(model(batch), batch, cfg)
            loss.backward()
        finally:
            model.backbone = backbone

    for p in model.parameters():  # the optimizer stage needs gradients to apply
        p.grad = torch.randn_like(p)
    return {"backbone fwd": (nothing, backbone_fwd), "backbone bwd": (backbone_graph, backbone_bwd),
            "transformer": (nothing, transformer), "optimizer": (nothing, lambda _: optimizer.step())}


def measure(args) -> list[dict]:
    overrides = dict(parse_override(text) for text in args.set)
    cfg = make_config(args.preset, **overrides)
    model = build_act(cfg).train()
    optimizer = torch.optim.AdamW(model.param_groups(cfg.lr, cfg.lr_backbone, cfg.weight_decay), fused=True)
    k, b = cfg.chunk_size, cfg.batch_size
    batch = {"qpos": torch.randn(b, cfg.state_dim), "action": torch.randn(b, k, cfg.action_dim),
             "is_pad": torch.zeros(b, k, dtype=torch.bool),
             "images": torch.randint(0, 256, (b, len(cfg.cameras), 3, *cfg.image_size), dtype=torch.uint8)}
    rows = []
    for name, (prepare, run) in stage_functions(model, cfg, batch, optimizer).items():
        seconds = median_seconds(prepare, run, args.iters)
        row = {"stage": name, "seconds": seconds}
        if name == "optimizer":
            n = sum(p.numel() for p in model.parameters())
            row["gb_per_s"] = n * 4 * 7 / seconds / 1e9  # fp32 param, grad, 2 moments: 4 reads, 3 writes
        else:
            counter, recorder = FlopCounterMode(display=False), OpRecorder()
            state = prepare()
            with counter, recorder:
                run(state)
            flops = counter.get_total_flops()
            alone = replay_seconds(recorder.calls, args.replays)
            row.update(flops=flops, tflops=flops / seconds / 1e12, alone_tflops=flops / alone / 1e12,
                       share=alone / seconds, ops=len(recorder.calls))
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="paper", help="ACT preset (default paper: one 480x640 camera)")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="preset override")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--iters", type=int, default=3, help="timed runs per stage (median)")
    parser.add_argument("--replays", type=int, default=3, help="timed replays per op shape (best)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()
    wall, own, machine = time.perf_counter(), time.process_time(), machine_cpu_s()
    rows = measure(args)
    others = (machine_cpu_s() - machine - (time.process_time() - own)) / (
        (time.perf_counter() - wall) * (os.cpu_count() or 1))
    total = sum(r["seconds"] for r in rows)
    print(f"ACT {args.preset} {' '.join(args.set)}, bf16 autocast, {args.threads} threads, torch {torch.__version__}")
    print(f"{'stage':14} {'time s':>8} {'share':>6} {'GFLOP':>8} {'TFLOP/s':>8} {'alone':>8} {'of alone':>9}")
    for r in rows:
        if "flops" in r:
            print(f"{r['stage']:14} {r['seconds']:8.3f} {r['seconds'] / total:6.0%} {r['flops'] / 1e9:8.1f} "
                  f"{r['tflops']:8.3f} {r['alone_tflops']:8.3f} {r['share']:9.0%}")
        else:
            print(f"{r['stage']:14} {r['seconds']:8.3f} {r['seconds'] / total:6.0%} {'':8} "
                  f"{r['gb_per_s']:7.1f} GB/s moved")
    by_stage = defaultdict(float, {r["stage"]: r["seconds"] for r in rows})
    print(f"sum of stages {total:.3f} s (backbone {by_stage['backbone fwd'] + by_stage['backbone bwd']:.3f} s); "
          f"others took {100 * max(others, 0):.0f} % of the machine's CPUs meanwhile")


if __name__ == "__main__":
    main()
