"""ACT speed on this CPU: training step and batch-1 control step, ours vs LeRobot.

Cases (each in its own subprocess, so peak memory is per case):
  paper-1cam fp32 / bf16   the paper preset, one 480x640 camera
  paper-4cam fp32 / bf16   the paper preset with 4 cameras (the real rig)
  paper1dec-1cam fp32/bf16 the paper preset with 1 decoder layer: LeRobot's default model
  cpu fp32 / bf16          the cpu preset (one 120x160 camera)
  cpufrozen fp32 / bf16    the cpu preset with the frozen batch norm it had before

A training step is forward + loss + backward + fused AdamW step at batch 8 on a prepared
batch (no data loading). A control step is one `ACTPolicy.select_action` with temporal
ensembling (m = 0.01), so the model runs every step: preprocessing, model, ensembling.

bf16 is allowed only if it leaves the loss curve unchanged, so the script also trains a
small model (the cpu preset's architecture on 96x128 images) on one fixed synthetic task
three times from the same initialization and data order: fp32, fp32 with another noise
seed (the noise floor: dropout and CVAE sampling), and bf16 autocast with the first seed.
The bf16 curve passes when its distance to the fp32 curve is within the noise floor.

With --lerobot-python PATH (a venv with lerobot==0.4.4), LeRobot's ACT runs on the same
shapes in subprocesses of the same run, in fp32 and under bf16 autocast (what its
`use_amp` gives on a CPU), and the ratios are taken against the faster of its two modes
for each of the training and the control step: the peer in its best mode.

The machine may be shared: each figure is the median of a few iterations, wall time and
process CPU time are both printed; with other jobs running, CPU time at 1 thread is the
steadier measure. "others %" is the share of the machine's CPUs that other processes
(or the hypervisor) used while a case was timed (/proc/stat): a 2-thread figure taken
with others above a few % is not a speed of this code (see `timed`). "faults/step" is the
minor page faults per training step, a count that load does not change: alohakit.memory
keeps freed memory in the process (--malloc-defaults leaves glibc's settings, to compare).

Usage:
  python benchmarks/bench_act_speed.py                       # all cases, 2 threads
  python benchmarks/bench_act_speed.py --cases paper-1cam-bf16 cpu-fp32 --iters 3
  python benchmarks/bench_act_speed.py --curve-only --curve-steps 150
  python benchmarks/bench_act_speed.py --lerobot-python /work/venv-lerobot/bin/python
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import textwrap
import time

import numpy as np
import torch

from alohakit.memory import keep_freed_memory, minor_page_faults
from alohakit.policies.act import act_loss, build_act
from alohakit.policies.act_policy import ACTPolicy
from alohakit.policies.config import ACTConfig, make_config

FOUR_CAMERAS = ("cam_high", "cam_low", "cam_left_wrist", "cam_right_wrist")
# name -> (preset, overrides, precision); "paper1dec" is LeRobot's default architecture (the
# paper's table with 1 decoder layer: lerobot/policies/act/configuration_act.py,
# n_decoder_layers = 1).
CASES = {
    "paper-1cam-fp32": ("paper", {}, "fp32"),
    "paper-1cam-bf16": ("paper", {}, "bf16"),
    "paper-4cam-fp32": ("paper", {"cameras": FOUR_CAMERAS}, "fp32"),
    "paper-4cam-bf16": ("paper", {"cameras": FOUR_CAMERAS}, "bf16"),
    "paper1dec-1cam-fp32": ("paper", {"dec_layers": 1}, "fp32"),
    "paper1dec-1cam-bf16": ("paper", {"dec_layers": 1}, "bf16"),
    "cpu-fp32": ("cpu", {}, "fp32"),
    "cpu-bf16": ("cpu", {}, "bf16"),
    # the cpu preset's norm before it became trainable batch norm: frozen folds into the
    # convolutions, batch norm runs as modules in training (both fold at inference)
    "cpufrozen-fp32": ("cpu", {"backbone_norm": "frozen"}, "fp32"),
    "cpufrozen-bf16": ("cpu", {"backbone_norm": "frozen"}, "bf16"),
}
# the LeRobot runs of this script: label -> (cameras, decoder layers)
LEROBOT_SHAPES = {"paper-1cam": (1, 7), "paper-4cam": (4, 7), "paper1dec-1cam": (1, 1)}


def synthetic_batch(cfg: ACTConfig, batch_size: int, seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    k = cfg.chunk_size
    batch = {
        "qpos": torch.randn(batch_size, cfg.state_dim, generator=g),
        "action": torch.randn(batch_size, k, cfg.action_dim, generator=g),
        "is_pad": torch.zeros(batch_size, k, dtype=torch.bool),
    }
    if cfg.cameras:
        batch["images"] = torch.randint(0, 256, (batch_size, len(cfg.cameras), 3, *cfg.image_size),
                                        generator=g, dtype=torch.uint8)
    return batch


def train_step_fn(model, optimizer, cfg: ACTConfig, precision: str, device: str = "cpu"):
    def step(batch):
        with torch.autocast(device, dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = model(batch)
            loss, logs = act_loss(out, batch, cfg)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return logs

    return step


def machine_cpu_s() -> float:
    """CPU seconds the whole machine has spent busy or stolen by the hypervisor (/proc/stat); nan elsewhere."""
    try:
        with open("/proc/stat") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return float("nan")
    # user nice system idle iowait irq softirq steal ...: all but idle and iowait
    busy = sum(fields[:8]) - fields[3] - fields[4]
    return busy / os.sysconf("SC_CLK_TCK")


def timed(fn, iters: int, warmup: int = 1) -> tuple[float, float, float]:
    """Median wall and median process-CPU seconds of `fn()` over `iters` calls, and the
    share of the machine's CPUs that other processes (or the hypervisor) took meanwhile.

    That share is what makes a figure trustworthy: with libgomp's spinning barriers, one
    other busy process on a 2-core machine makes a 2-thread batch-1 control step several
    times slower.
    """
    for _ in range(warmup):
        fn()
    walls, cpus = [], []
    start_wall, start_own, start_machine = time.perf_counter(), time.process_time(), machine_cpu_s()
    for _ in range(iters):
        w, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    others = machine_cpu_s() - start_machine - (time.process_time() - start_own)
    share = max(0.0, others) / ((time.perf_counter() - start_wall) * (os.cpu_count() or 1))
    return statistics.median(walls), statistics.median(cpus), share


def run_case(name: str, iters: int, control_iters: int, malloc_defaults: bool = False,
             device: str = "cpu") -> dict:
    """One case in this process: train step, control step, peak RSS (and on CUDA peak GPU memory)."""
    preset, overrides, precision = CASES[name]
    cfg = make_config(preset, **overrides)
    cameras = cfg.cameras
    if not malloc_defaults:
        keep_freed_memory()  # as the trainer does on the CPU
    torch.manual_seed(0)
    model = build_act(cfg).to(device).train()
    optimizer = torch.optim.AdamW(model.param_groups(cfg.lr, cfg.lr_backbone, cfg.weight_decay), fused=True)
    batch = {key: value.to(device) for key, value in synthetic_batch(cfg, cfg.batch_size, seed=0).items()}
    step = train_step_fn(model, optimizer, cfg, precision, device)
    # a GPU runs asynchronously: each timed call waits for its kernels
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    for _ in range(2):  # warm-up: first allocations, oneDNN primitives, the heap settling
        step(batch)
    sync()
    faults = minor_page_faults()
    train_wall, train_cpu, train_others = timed(lambda: (step(batch), sync()), iters, warmup=0)
    train_faults = (minor_page_faults() - faults) / iters

    stats = {key: {"mean": [0.0] * 14, "std": [1.0] * 14} for key in ("qpos", "action")}
    policy = ACTPolicy(model, cfg, stats, temporal_ensemble_m=0.01, device=device, precision=precision)
    rng = np.random.default_rng(0)
    h, w = cfg.image_size
    obs = {"qpos": rng.normal(size=14),
           "images": {cam: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for cam in cameras}}
    policy.reset()
    control_wall, control_cpu, control_others = timed(lambda: policy.select_action(obs), control_iters, warmup=2)
    return {
        "case": name, "threads": torch.get_num_threads(),
        "train_s": train_wall, "train_cpu_s": train_cpu, "train_faults": train_faults,
        "control_ms": 1e3 * control_wall, "control_cpu_ms": 1e3 * control_cpu,
        "others_pct": 100 * max(train_others, control_others),
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        **({"peak_gpu_gb": torch.cuda.max_memory_allocated() / 2**30} if device == "cuda" else {}),
    }


# ---------------------------------------------------------------- loss-curve check (fp32 vs bf16)


def curve_task(cfg: ACTConfig, n_samples: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """A learnable toy task: a bright square's column and row give the phase of a sinusoidal
    14-d trajectory; qpos is the trajectory now, the action chunk its next k steps."""
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.image_size
    k = cfg.chunk_size
    phase = torch.rand(n_samples, generator=g) * 2 * np.pi  # (N,)
    t = torch.arange(k + 1, dtype=torch.float32)  # (k+1,)
    joints = torch.arange(14, dtype=torch.float32) * 0.3  # (14,)
    traj = torch.sin(0.08 * t[None, :, None] + phase[:, None, None] + joints)  # (N, k+1, 14)
    images = torch.randint(0, 40, (n_samples, 1, 3, h, w), generator=g, dtype=torch.uint8)
    cols = (phase / (2 * np.pi) * (w - 12)).long()
    rows = ((torch.cos(phase) + 1) / 2 * (h - 12)).long()
    for i in range(n_samples):
        images[i, 0, :, rows[i]:rows[i] + 12, cols[i]:cols[i] + 12] = 255
    return {"qpos": traj[:, 0], "action": traj[:, 1:], "images": images,
            "is_pad": torch.zeros(n_samples, k, dtype=torch.bool)}


def train_curve(cfg: ACTConfig, data, steps: int, precision: str, noise_seed: int, init_state) -> list[float]:
    model = build_act(cfg)
    model.load_state_dict(init_state)
    model.train()
    optimizer = torch.optim.AdamW(model.param_groups(cfg.lr, cfg.lr_backbone, cfg.weight_decay), fused=True)
    step = train_step_fn(model, optimizer, cfg, precision)
    order = torch.Generator().manual_seed(123)  # the same batches for every run
    torch.manual_seed(noise_seed)  # dropout and CVAE sampling
    n = data["qpos"].shape[0]
    losses = []
    for _ in range(steps):
        idx = torch.randint(0, n, (cfg.batch_size,), generator=order)
        logs = step({key: value[idx] for key, value in data.items()})
        losses.append(logs["l1"].item())
    return losses


def smooth(values: list[float], window: int) -> np.ndarray:
    v = np.asarray(values)
    return np.convolve(v, np.ones(window) / window, mode="valid")


def curve_check(steps: int) -> dict:
    cfg = make_config("cpu", image_size=(96, 128), chunk_size=20, lr=1e-4, lr_backbone=1e-4, kl_weight=10.0)
    data = curve_task(cfg, n_samples=256)
    torch.manual_seed(0)
    init_state = build_act(cfg).state_dict()
    runs = {
        "fp32": train_curve(cfg, data, steps, "fp32", noise_seed=1, init_state=init_state),
        "fp32-other-seed": train_curve(cfg, data, steps, "fp32", noise_seed=2, init_state=init_state),
        "bf16": train_curve(cfg, data, steps, "bf16", noise_seed=1, init_state=init_state),
    }
    window = max(5, steps // 10)
    ref = smooth(runs["fp32"], window)
    floor = np.abs(smooth(runs["fp32-other-seed"], window) - ref)
    diff = np.abs(smooth(runs["bf16"], window) - ref)
    return {"steps": steps, "window": window, "curves": runs,
            "noise_floor_mean": float(floor.mean()), "bf16_diff_mean": float(diff.mean()),
            "first_l1": float(ref[0]), "last_l1": float(ref[-1]),
            "passes": bool(diff.mean() <= 1.5 * floor.mean())}


# ---------------------------------------------------------------- LeRobot 0.4.4 on the same shapes

LEROBOT_SCRIPT = textwrap.dedent('''
    import json, statistics, sys, time, resource
    import torch
    torch.set_num_threads(int(sys.argv[1]))
    cameras, dec_layers, iters = int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    amp = torch.autocast("cpu", dtype=torch.bfloat16, enabled=sys.argv[5] == "bf16")
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    names = [f"observation.images.cam{i}" for i in range(cameras)]
    feats = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(14,))}
    feats.update({n: PolicyFeature(type=FeatureType.VISUAL, shape=(3, 480, 640)) for n in names})
    # the paper's Table, as our paper preset; LeRobot's decoder reads its last layer, as ours
    cfg = ACTConfig(input_features=feats,
                    output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(14,))},
                    chunk_size=100, n_action_steps=1, dim_model=512, n_heads=8, dim_feedforward=3200,
                    n_encoder_layers=4, n_decoder_layers=dec_layers, n_vae_encoder_layers=4, kl_weight=10.0,
                    dropout=0.1, pretrained_backbone_weights=None, temporal_ensemble_coeff=0.01,
                    device="cpu")
    policy = ACTPolicy(cfg)
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-5, weight_decay=1e-4)
    b = 8
    batch = {"observation.state": torch.randn(b, 14), "action": torch.randn(b, 100, 14),
             "action_is_pad": torch.zeros(b, 100, dtype=torch.bool)}
    batch.update({n: torch.rand(b, 3, 480, 640) for n in names})
    def step():
        with amp:
            loss, _ = policy.forward(batch)
        opt.zero_grad(); loss.backward(); opt.step()
    def timed(fn, n, warmup=1):
        for _ in range(warmup): fn()
        w, c = [], []
        for _ in range(n):
            t, p = time.perf_counter(), time.process_time(); fn()
            w.append(time.perf_counter() - t); c.append(time.process_time() - p)
        return statistics.median(w), statistics.median(c)
    train, train_cpu = timed(step, iters)
    policy.eval(); policy.reset()
    obs = {"observation.state": torch.randn(1, 14)}
    obs.update({n: torch.rand(1, 3, 480, 640) for n in names})
    with torch.inference_mode(), amp:
        control, control_cpu = timed(lambda: policy.select_action(obs), max(5, iters * 3), warmup=2)
    print(json.dumps({"train_s": train, "train_cpu_s": train_cpu, "control_ms": 1e3 * control,
                      "control_cpu_ms": 1e3 * control_cpu, "torch": torch.__version__,
                      "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}))
''')


LEROBOT_PRECISIONS = ("fp32", "bf16")


def run_lerobot(python: str, threads: int, cameras: int, dec_layers: int, iters: int,
                precision: str) -> dict | None:
    result = subprocess.run([python, "-c", LEROBOT_SCRIPT, str(threads), str(cameras), str(dec_layers), str(iters),
                             precision], capture_output=True, text=True)
    if result.returncode != 0:
        print(f"LeRobot run failed ({python}):\n{result.stderr[-2000:]}")
        return None
    return json.loads(result.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------- driver


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES),
                        help="which cases to time (default: all)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads (default 2, the targets' setting)")
    parser.add_argument("--iters", type=int, default=3, help="timed training steps per case (median)")
    parser.add_argument("--control-iters", type=int, default=10, help="timed control steps per case (median)")
    parser.add_argument("--curve-steps", type=int, default=150, help="steps of each loss-curve run")
    parser.add_argument("--skip-curve", action="store_true", help="skip the fp32/bf16 loss-curve check")
    parser.add_argument("--curve-only", action="store_true", help="run only the loss-curve check")
    parser.add_argument("--lerobot-python", help="python of a venv with lerobot==0.4.4: time LeRobot's ACT too, "
                                                 "in fp32 and bf16 autocast")
    parser.add_argument("--malloc-defaults", action="store_true",
                        help="leave glibc's malloc settings alone (alohakit.memory not applied), for comparison")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                        help="where to time our cases (cuda: one GPU; LeRobot and the curve check stay on the CPU)")
    parser.add_argument("--one-case", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    return parser.parse_args()


def time_cases(args: argparse.Namespace) -> dict[str, dict]:
    """Each case in its own subprocess; prints a row per case."""
    print(f"{'case':22} {'train step s':>12} {'(cpu s)':>8} {'control ms':>11} {'(cpu ms)':>9} {'peak GB':>8} "
          f"{'others %':>8} {'faults/step':>11}")
    results = {}
    for name in args.cases:
        cmd = [sys.executable, __file__, "--one-case", name, "--threads", str(args.threads),
               "--iters", str(args.iters), "--control-iters", str(args.control_iters), "--device", args.device]
        cmd += ["--malloc-defaults"] if args.malloc_defaults else []
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            print(f"{name:22} failed:\n{out.stderr[-2000:]}")
            continue
        r = results[name] = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{name:22} {r['train_s']:12.2f} {r['train_cpu_s']:8.2f} {r['control_ms']:11.1f} "
              f"{r['control_cpu_ms']:9.1f} {r['peak_rss_gb']:8.2f} {r['others_pct']:8.0f} "
              f"{r['train_faults']:11.0f}" + (f"  GPU {r['peak_gpu_gb']:.1f} GB" if "peak_gpu_gb" in r else ""),
              flush=True)
    busy = [name for name, r in results.items() if r["others_pct"] > 5]
    if busy:
        print(f"warning: other processes used the CPUs while timing {busy}; rerun those on a quiet machine")
    return results


def time_lerobot(args: argparse.Namespace, results: dict[str, dict]) -> dict[str, dict[str, dict]]:
    """LeRobot on the shapes of the timed cases, in each of its precisions: label -> precision -> figures."""
    peers: dict[str, dict[str, dict]] = {}
    for label, (cams, dec_layers) in LEROBOT_SHAPES.items():
        if not any(name.rsplit("-", 1)[0] == label for name in results):
            continue
        for precision in LEROBOT_PRECISIONS:
            p = run_lerobot(args.lerobot_python, args.threads, cams, dec_layers, args.iters, precision)
            if p is None:
                continue
            peers.setdefault(label, {})[precision] = p
            print(f"{'lerobot ' + label + '-' + precision:22} {p['train_s']:12.2f} {p['train_cpu_s']:8.2f} "
                  f"{p['control_ms']:11.1f} {p['control_cpu_ms']:9.1f} {p['peak_rss_gb']:8.2f}"
                  f"  (its torch {p['torch']})", flush=True)
    return peers


def print_ratios(results: dict[str, dict], peers: dict[str, dict[str, dict]]) -> None:
    """Each case against the peer's faster mode, separately for training and control."""
    print("\nratios against LeRobot's faster mode, measured in this run (> 1: we are faster)")
    for name, r in results.items():
        modes = peers.get(name.rsplit("-", 1)[0])
        if not modes:
            continue
        train_mode = min(modes, key=lambda m: modes[m]["train_s"])
        control_mode = min(modes, key=lambda m: modes[m]["control_ms"])
        print(f"  {name:22} train {modes[train_mode]['train_s'] / r['train_s']:5.2f}x (LeRobot {train_mode})  "
              f"control {modes[control_mode]['control_ms'] / r['control_ms']:5.2f}x (LeRobot {control_mode})"
              f"   cpu time: train {modes[train_mode]['train_cpu_s'] / r['train_cpu_s']:5.2f}x  "
              f"control {modes[control_mode]['control_cpu_ms'] / r['control_cpu_ms']:5.2f}x")


def print_curve(steps: int) -> None:
    print(f"\nloss-curve check: cpu-preset architecture, 96x128, k 20, {steps} steps, same init and batches")
    c = curve_check(steps)
    w = c["window"]
    for name, losses in c["curves"].items():
        s = smooth(losses, w)
        marks = " ".join(f"{v:.3f}" for v in s[:: max(1, len(s) // 8)])
        print(f"  {name:16} smoothed L1 ({w}-step window): {marks}")
    print(f"  mean |fp32(seed 2) - fp32(seed 1)| = {c['noise_floor_mean']:.4f} (noise floor)")
    print(f"  mean |bf16(seed 1) - fp32(seed 1)| = {c['bf16_diff_mean']:.4f}")
    print(f"  L1 {c['first_l1']:.3f} -> {c['last_l1']:.3f};  bf16 leaves the curve unchanged: "
          f"{'yes' if c['passes'] else 'NO'} (within 1.5x the noise floor)")


def main() -> int:
    args = parse_args()
    torch.set_num_threads(args.threads)
    if args.one_case:
        print(json.dumps(run_case(args.one_case, args.iters, args.control_iters, args.malloc_defaults, args.device)))
        return 0
    print(f"torch {torch.__version__}, {args.threads} threads; the machine may be shared: medians, "
          f"wall and CPU time\n")
    if not args.curve_only:
        results = time_cases(args)
        if args.lerobot_python:
            print_ratios(results, time_lerobot(args, results))
    if not args.skip_curve:
        print_curve(args.curve_steps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
