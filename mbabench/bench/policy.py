"""`mbabench bench policy`: inference latency, training step time and peak memory of dp, dp_mba, dp3, dp3_mba.

All four are measured in one process on the same device with the same denoising steps (the
profile's), on synthetic MetaWorld-shaped inputs, so the MBA/base ratios compare like with like.
The paper reports 197.50 ms (DP+MBA) / 95.98 ms (DP) = 2.06x per chunk, excluding the visual
backbone; we time the whole `predict_action` call (encoder included) for one observation.

Every policy is measured on two paths with the same weights: `plain` (fp32 eager, the reference
implementation) and `fast` (the profile's precision and the fast hot path), alternating within each
repetition so that load on a shared machine hits both alike; the ratios are what to quote.
"""

from __future__ import annotations

import copy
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


PATHS = ("plain", "fast")
"""`plain`: float32 eager, the reference implementation (`set_fast_path(False)`); `fast`: the fast
path at the profile's precision (and `training.compile` where set), what `mbabench train` runs."""


def bench_policy(device: str = "auto", config: str = "cpu", task: str = "metaworld/hammer", batch_size: int | None = None,
                 repeats: int = 5, policies: tuple[str, ...] = tuple(POLICIES), overrides: dict | None = None) -> dict:
    """Measure every policy on both paths, side by side in one process (the two paths alternate
    within each measurement, so machine load hits both alike); returns {'rows': [...], 'ratios': {...}, ...}."""
    from mbabench.devices import resolve_device
    from mbabench.precision import resolve_precision

    if config not in ("paper", "cpu", "smoke"):
        raise MbabenchError(f"--config must be paper, cpu or smoke, got {config!r}")
    if repeats < 1:
        raise MbabenchError("repeats must be >= 1")
    if batch_size is not None and batch_size < 1:
        raise MbabenchError(f"--batch must be at least 1, got {batch_size}")
    dev = resolve_device(device)
    spec = get_task(task)
    profile = resolve_profile(config, overrides)
    precision = {"plain": "fp32", "fast": resolve_precision(profile.training.precision, dev)}
    batch = batch_size if batch_size is not None else profile.training.batch_size
    rows = [_bench_one(pid, spec, profile, dev, precision, batch, repeats) for pid in policies]
    return {"device": str(dev), "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else "cpu",
            "torch_threads": torch.get_num_threads(), "config": config, "task": task, "repeats": repeats, "rows": rows,
            "ratios": _ratios(rows),
            "paper": {"dp_ms": PAPER_DP_MS, "dp_mba_ms": PAPER_DP_MBA_MS, "ratio": PAPER_DP_MBA_MS / PAPER_DP_MS}}


class _TwoPaths:
    """One policy's weights on both paths (`plain`: an fp32 eager copy; `fast`: the profile's precision
    and hot path), an optimizer each, and the synthetic inputs both read."""

    def __init__(self, pid: str, spec, profile, dev: torch.device, precision: dict[str, str], batch: int):
        from mbabench.policies.encoders import compile_hot_path, set_fast_path

        torch.manual_seed(0)
        fast = build_task_policy(pid, spec, profile)
        fast.fit_normalizer(_fit_arrays(spec))
        fast.to(dev)
        self.models = {"plain": set_fast_path(copy.deepcopy(fast), False), "fast": fast}
        if profile.training.compile:
            compile_hot_path(fast)
        self.heads = heads = fast.host if uses_object_motion(pid) else fast  # horizons and scheduler
        self.obs = synthetic_batch(spec, 1, heads.horizon, heads.n_obs_steps, dev)
        self.train_batch = synthetic_batch(spec, batch, heads.horizon, heads.n_obs_steps, dev)
        self.optimizers = {k: torch.optim.AdamW(m.parameters(), lr=1e-4) for k, m in self.models.items()}
        self.dev, self.precision = dev, precision

    def train_step(self, path: str) -> None:
        from mbabench.precision import autocast

        with autocast(self.dev, self.precision[path]):
            loss = self.models[path].compute_loss(self.train_batch)["loss"]
        loss.backward()
        self.optimizers[path].step()
        self.optimizers[path].zero_grad(set_to_none=True)

    def infer(self, path: str) -> None:
        from mbabench.precision import autocast

        gen = torch.Generator(device=self.dev).manual_seed(0)
        with autocast(self.dev, self.precision[path]):
            self.models[path].predict_action(self.obs, gen)

    def set_training(self, mode: bool) -> None:
        for m in self.models.values():
            m.train(mode)


def _bench_one(pid: str, spec, profile, dev: torch.device, precision: dict[str, str], batch: int, repeats: int) -> dict:
    """One policy's row: its size, each path's peak memory alone, and the median inference and
    training-step times of the two paths measured side by side; `fast` is what the row quotes."""
    paths = _TwoPaths(pid, spec, profile, dev, precision, batch)
    models = paths.models
    row = {"policy": pid, "parameters": sum(p.numel() for p in models["fast"].parameters()),
           "parameters_plain": sum(p.numel() for p in models["plain"].parameters()),
           "denoising_steps": paths.heads.scheduler_config.num_inference_steps * (2 if uses_object_motion(pid) else 1),
           "train_batch": batch, "precision": precision["fast"], "compile": profile.training.compile}
    for path in PATHS:  # peak memory of each path alone: one inference and one training step
        with PeakMemory(dev) as mem:
            models[path].eval()
            paths.infer(path)
            models[path].train()
            paths.train_step(path)
        row[f"peak_memory_mb_{path}"] = mem.peak_mb
        row["memory_kind"] = mem.kind
    paths.set_training(False)
    row.update({f"infer_ms_{k}": v for k, v in _timed_pair(paths.infer, dev, repeats).items()})
    paths.set_training(True)
    row.update({f"train_step_ms_{k}": v for k, v in _timed_pair(paths.train_step, dev, max(1, repeats // 2)).items()})
    row["infer_speedup"] = row["infer_ms_plain"] / row["infer_ms_fast"]
    row["train_speedup"] = row["train_step_ms_plain"] / row["train_step_ms_fast"]
    row["infer_ms_per_chunk"], row["train_step_ms"] = row["infer_ms_fast"], row["train_step_ms_fast"]
    row["peak_memory_mb"] = row["peak_memory_mb_fast"]
    return row


def _ratios(rows: list[dict]) -> dict[str, float]:
    """MBA's cost over its host's, per path: inference and training step."""
    by = {r["policy"]: r for r in rows}
    ratios = {}
    for host in ("dp", "dp3"):
        if host in by and f"{host}_mba" in by:
            mba, base = by[f"{host}_mba"], by[host]
            for path in PATHS:
                ratios[f"{host}_mba/{host} inference ({path})"] = mba[f"infer_ms_{path}"] / base[f"infer_ms_{path}"]
                ratios[f"{host}_mba/{host} train step ({path})"] = mba[f"train_step_ms_{path}"] / base[f"train_step_ms_{path}"]
    return ratios


def _timed_pair(fn, device: torch.device, repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median ms of fn('plain') and fn('fast'), alternating the two in every repetition."""
    times: dict[str, list[float]] = {p: [] for p in PATHS}
    for i in range(warmup + repeats):
        for path in PATHS:
            ms = _timed(lambda: fn(path), device, 1, warmup=0)
            if i >= warmup:
                times[path].append(ms)
    return {p: statistics.median(t) for p, t in times.items()}


def policy_lines(res: dict) -> list:
    """What `bench policy` prints of `bench_policy`'s result: the table of both paths, the ratios, the paper's."""
    from rich.table import Table

    r0 = res["rows"][0]
    table = Table(title=f"bench policy ({res['config']} config, {res['device_name']}, {res['torch_threads']} threads): "
                        f"plain fp32 eager vs fast ({r0['precision']}{', compiled' if r0['compile'] else ''})")
    for col in ("policy", "params", "denoise steps", "infer ms/chunk plain", "fast", "ratio",
                f"train ms/step (B={r0['train_batch']}) plain", "fast", "ratio", "peak MB plain", "fast"):
        table.add_column(col)
    for r in res["rows"]:
        table.add_row(r["policy"], f"{r['parameters'] / 1e6:.2f}M", str(r["denoising_steps"]),
                      f"{r['infer_ms_plain']:.1f}", f"{r['infer_ms_fast']:.1f}", f"{r['infer_speedup']:.2f}x",
                      f"{r['train_step_ms_plain']:.0f}", f"{r['train_step_ms_fast']:.0f}", f"{r['train_speedup']:.2f}x",
                      f"{r['peak_memory_mb_plain']:.0f}", f"{r['peak_memory_mb_fast']:.0f}")
    paper = res["paper"]
    return [table, *(f"{k}: {v:.2f}x" for k, v in res["ratios"].items()),
            f"paper (DP, excluding the backbone): {paper['dp_mba_ms']} / {paper['dp_ms']} ms = {paper['ratio']:.2f}x"]
