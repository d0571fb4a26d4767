"""`mbabench bench policy`: inference latency, training step time and peak memory of dp, dp_mba, dp3, dp3_mba.

All four are measured in one process on the same device with the same denoising steps (the
profile's), on synthetic MetaWorld-shaped inputs, so the MBA/base ratios compare like with like.
The paper reports 197.50 ms (DP+MBA) / 95.98 ms (DP) = 2.06x per chunk, excluding the visual
backbone; we time the whole `predict_action` call (encoder included) for one observation.
"""

from __future__ import annotations

import statistics
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch

from mbabench import constants as C
from mbabench.errors import MbabenchError
from mbabench.policies import POLICIES, build_task_policy, uses_object_motion
from mbabench.profiles import resolve_profile
from mbabench.tasks import get_task

PAPER_DP_MS, PAPER_DP_MBA_MS = 95.98, 197.50


def synthetic_batch(spec, batch: int, horizon: int, n_obs_steps: int, device) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    b = {
        C.POINT_CLOUD: torch.randn(batch, n_obs_steps, spec.num_points, 3, generator=g),
        C.IMAGE: torch.rand(batch, n_obs_steps, 3, spec.image_size, spec.image_size, generator=g),
        C.AGENT_POS: torch.randn(batch, n_obs_steps, spec.agent_pos_dim, generator=g),
        C.ACTION: torch.rand(batch, horizon, spec.action_dim, generator=g) * 2 - 1,
        C.OBJECT_MOTION: torch.rand(batch, horizon, 9, generator=g) * 2 - 1,
    }
    return {k: v.to(device) for k, v in b.items()}


def _fit_arrays(spec) -> dict[str, np.ndarray]:
    """Unit-range statistics: the benchmark needs a fitted normalizer, not real data."""
    lo_hi = lambda d: np.stack([-np.ones(d), np.ones(d)]).astype(np.float32)  # noqa: E731
    return {C.ACTION: lo_hi(spec.action_dim), C.AGENT_POS: lo_hi(spec.agent_pos_dim), C.POINT_CLOUD: lo_hi(3), C.OBJECT_MOTION: lo_hi(9)}


class PeakMemory:
    """Peak memory of a block: CUDA max_memory_allocated on GPU; on CPU the process's peak RSS
    (VmHWM, reset through /proc/self/clear_refs) and the peak of Python-level allocations (tracemalloc)."""

    def __init__(self, device: torch.device):
        self.device = device

    def __enter__(self):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
        else:
            try:
                Path("/proc/self/clear_refs").write_text("5")
            except OSError:
                pass
            tracemalloc.start()
        return self

    def __exit__(self, *exc):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            self.peak_mb = torch.cuda.max_memory_allocated(self.device) / 2**20
            self.kind = "cuda_max_allocated"
        else:
            _, py_peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
            self.peak_mb = _vm_hwm_mb()
            self.python_peak_mb = py_peak / 2**20
            self.kind = "rss_peak"


def _vm_hwm_mb() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _timed(fn, device: torch.device, repeats: int, warmup: int = 1) -> float:
    """Median wall time of fn() in ms (CUDA synchronized)."""
    times = []
    for i in range(warmup + repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def bench_policy(device: str = "auto", config: str = "cpu", task: str = "metaworld/hammer", batch_size: int | None = None,
                 repeats: int = 5, policies: tuple[str, ...] = tuple(POLICIES)) -> dict:
    """Measure every policy; returns {'rows': [...], 'ratios': {...}, ...} (also what the CLI writes as JSON)."""
    from mbabench.checkpoint import resolve_device

    if config not in ("paper", "cpu", "smoke"):
        raise MbabenchError(f"--config must be paper, cpu or smoke, got {config!r}")
    if repeats < 1:
        raise MbabenchError("repeats must be >= 1")
    dev = resolve_device(device)
    spec = get_task(task)
    profile = resolve_profile(config)
    batch = batch_size or profile.training.batch_size
    rows = []
    for pid in policies:
        torch.manual_seed(0)
        policy = build_task_policy(pid, spec, profile)
        policy.fit_normalizer(_fit_arrays(spec))
        policy.to(dev)
        heads = policy.host if uses_object_motion(pid) else policy
        obs = synthetic_batch(spec, 1, heads.horizon, heads.n_obs_steps, dev)
        train_batch = synthetic_batch(spec, batch, heads.horizon, heads.n_obs_steps, dev)
        optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-4)

        def train_step():
            loss = policy.compute_loss(train_batch)["loss"]
            loss.backward()
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)

        with PeakMemory(dev) as mem:
            policy.eval()
            gen = torch.Generator(device=dev).manual_seed(0)
            infer_ms = _timed(lambda: policy.predict_action(obs, gen), dev, repeats)
            policy.train()
            train_ms = _timed(train_step, dev, max(1, repeats // 2))
        rows.append({"policy": pid, "parameters": sum(p.numel() for p in policy.parameters()),
                     "denoising_steps": heads.scheduler_config.num_inference_steps * (2 if uses_object_motion(pid) else 1),
                     "infer_ms_per_chunk": infer_ms, "train_step_ms": train_ms, "train_batch": batch,
                     "peak_memory_mb": mem.peak_mb, "memory_kind": mem.kind})
        del policy, optimizer
    by = {r["policy"]: r for r in rows}
    ratios = {}
    for host in ("dp", "dp3"):
        if host in by and f"{host}_mba" in by:
            ratios[f"{host}_mba/{host} inference"] = by[f"{host}_mba"]["infer_ms_per_chunk"] / by[host]["infer_ms_per_chunk"]
            ratios[f"{host}_mba/{host} train step"] = by[f"{host}_mba"]["train_step_ms"] / by[host]["train_step_ms"]
    return {"device": str(dev), "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
            "torch_threads": torch.get_num_threads(), "config": config, "task": task, "repeats": repeats, "rows": rows,
            "ratios": ratios, "paper": {"dp_ms": PAPER_DP_MS, "dp_mba_ms": PAPER_DP_MBA_MS, "ratio": PAPER_DP_MBA_MS / PAPER_DP_MS}}
