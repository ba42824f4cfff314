"""Training throughput of the paper's multi-task model, every way, in one run.

(a) this implementation: fused tree passes (one autograd node per pass, feature-major
    states) — and, as the baseline it replaced, the same passes module by module;
(b) the same model with each pass written on PyTorch Geometric's `MessagePassing` over the
    batched graph (one `propagate` per level over that level's edges);
(c) a batch-size-1 loop over edges, as the earlier public code for the paper did.

All share the weights, so their losses are first checked to agree. The model: tree
structure and pose encoders, 2 round trips, hidden 8, embedding 8, the IK decoder; the
same shuffled training poses at batch 1,024, 4,096 and 16,384 for every variant; eager
and under `torch.compile`, in one process (torch's default threads) and as 2 DDP ranks of
one thread each (gloo), so every ratio compares like with like. Then a profile of (a) at
batch 4,096: ops per step and the five ops that take the most time. Optionally one epoch
at paper scale, and optionally the spatial preset's tree model (the one the spatial
pipeline trains and ships) at its batch of 512 and at 2,048, with its profile.

    python benchmarks/bench_train.py --data data/quick
    python benchmarks/bench_train.py --data data/quick --paper-data data/paper
    python benchmarks/bench_train.py --data data/quick --spatial-data data/spatial-bench
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch_geometric.nn import MessagePassing

from robot_embed.batching import StructureTable
from robot_embed.batching.tree_batch import TreeBatch
from robot_embed.data import GenerateConfig, generate_dataset, load_dataset
from robot_embed.data.generate import read_manifest
from robot_embed.models import EncoderConfig, TreeMessagePassing, TreeSchedule
from robot_embed.models.build import build_model
from robot_embed.models.message_passing import module_by_module
from robot_embed.reproduce.presets import PRESETS
from robot_embed.reproduce.spatial import plan
from robot_embed.training import RunConfig, train
from robot_embed.training.loop import Samples, epoch_order


class PyGTreeMessagePassing(MessagePassing):
    """A `TreeMessagePassing` step on PyG: per level, propagate over that level's edges,
    then update the receivers (the usual PyG form: full-graph buffers per call)."""

    def __init__(self, source: TreeMessagePassing) -> None:
        super().__init__(aggr="mean" if source.aggregation == "mean" else source.aggregation)
        self.source = source

    def message(self, h_j: Tensor) -> Tensor:
        return self.source.message(h_j)

    def forward(self, h: Tensor, batch: TreeBatch) -> Tensor:  # type: ignore[override]
        levels = range(1, len(batch.flat.layout.levels))
        if self.source.direction == "up":
            levels = reversed(levels)
        for d in levels:
            nodes = batch.flat.layout.levels[d].nodes
            parents = batch.flat.parent[nodes]
            if self.source.direction == "down":
                edges, receivers = torch.stack([parents, nodes]), nodes
            else:
                edges = torch.stack([nodes, parents])
                receivers = batch.flat.layout.levels[d - 1].nodes[
                    batch.flat.layout.levels[d].receivers
                ]
            aggregated = self.propagate(edges, h=h)  # (N, H), zero where nothing arrives
            h = h.index_copy(0, receivers, self.source._update(h[receivers], aggregated[receivers]))
        return h


class PyGSchedule(nn.Module):
    """A `TreeSchedule` of PyG steps on node states in node order (rows), the PyG layout;
    it takes and gives the schedule's feature-major states in level order."""

    def __init__(self, source: nn.Module) -> None:
        super().__init__()
        self.steps = nn.ModuleList(PyGTreeMessagePassing(step) for step in source.steps)

    def forward(self, levels: Tensor, batch: TreeBatch) -> Tensor:
        h = batch.from_levels(levels.t())
        for step in self.steps:
            h = step(h, batch)
        return batch.to_levels(h).t()


def to_pyg(model: nn.Module) -> nn.Module:
    twin = copy.deepcopy(model)
    owners = [m for m in twin.modules() if isinstance(getattr(m, "schedule", None), TreeSchedule)]
    for module in owners:
        module.schedule = PyGSchedule(module.schedule)
    return twin


def edge_loop_forward(model: nn.Module, samples: Samples, index: int) -> Tensor:
    """The loss of one sample, with a Python loop over the edges of each tree."""
    structure, inverse, poses, true_angles, targets = samples.inputs(
        torch.tensor([index]), 0, torch.device("cpu")
    )
    ee = targets.position[:, :2]  # the paper's model: the primary EE in the plane

    def run_schedule(schedule: nn.Module, h: Tensor, batch: TreeBatch) -> Tensor:
        rows = list(h.unbind(0))
        parents = batch.flat.parent.tolist()
        for step in schedule.steps:
            if step.direction == "down":
                for node in range(1, len(rows)):
                    m = step.message(rows[parents[node]][None])
                    rows[node] = step._update(rows[node][None], m)[0]
            else:
                for node in range(len(rows) - 1, 0, -1):
                    parent = parents[node]
                    children = [c for c in range(len(rows)) if parents[c] == parent]
                    if node != max(children):
                        continue
                    m = torch.stack([step.message(rows[c][None])[0] for c in children]).mean(0)
                    rows[parent] = step._update(rows[parent][None], m[None])[0]
        return torch.stack(rows)

    def encode(encoder: nn.Module, batch: TreeBatch) -> Tensor:
        h = run_schedule(encoder.schedule, encoder.project(batch.x), batch)
        return encoder.readout(h[batch.flat.root])

    z_s = encode(model.structure_encoder, structure)[inverse]
    ee_pred = model.fk_head(torch.cat([z_s, encode(model.pose_encoder, poses)], -1))
    decoder = model.pose_decoder
    z_p = model.ik_head(torch.cat([z_s, ee], -1))
    is_root = (poses.flat.parent < 0).float()
    position = torch.stack(
        [poses.flat.is_end_effector.float(), is_root, poses.flat.depth.float() / 8], -1
    )
    h = decoder.project(torch.cat([z_p[poses.flat.graph], position], -1))
    features = decoder.out(run_schedule(decoder.schedule, h, poses))
    predicted = torch.atan2(features[:, 0], features[:, 1])
    joints = poses.flat.joint_column >= 0
    ik = torch.remainder(predicted - true_angles + torch.pi, 2 * torch.pi) - torch.pi
    return 5.0 * (ee_pred - ee).abs().mean() + 0.5 * ik[joints].abs().mean()


#: Batch sizes of every row; each times about 64k samples after 3 warm-up steps.
BATCHES = (1024, 4096, 16384)


def timed_steps(batch: int) -> int:
    return max(6, 65536 // batch)


def shuffled(samples: Samples) -> Tensor:
    """The training poses in the order of the loop's first epoch: every variant's batches."""
    return samples.train[epoch_order(samples.train.numel(), seed=0, epoch=0)]


def train_step(
    model: nn.Module, optimizer: torch.optim.Optimizer, samples: Samples, index: Tensor, i: int
) -> None:
    loss, _ = model(*samples.inputs(index, i, torch.device("cpu")))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


def time_batched(
    model: nn.Module, samples: Samples, batch: int, rank: int = 0, world: int = 1
) -> tuple[float, float]:
    """(samples/s over shuffled batches after 3 warm-up steps, warm-up seconds).

    Batches mix robots and joint counts, as in training; every variant sees the same ones.
    Under DDP each of ``world`` ranks takes its slice of each global batch of ``batch``.
    The optimizer is the training loop's (Adam, one fused kernel).
    """
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, fused=True)
    order = shuffled(samples)
    steps = timed_steps(batch)
    if (steps + 3) * batch > order.numel():
        raise SystemExit(f"--data has {order.numel():,} training poses; batch {batch} needs more")
    began = time.perf_counter()
    for i in range(steps + 3):
        if i == 3:
            start = time.perf_counter()
        train_step(model, optimizer, samples, order[i * batch : (i + 1) * batch][rank::world], i)
    return steps * batch / (time.perf_counter() - start), start - began


def paper_model(data_path: Path, batch_size: int, **changes: object) -> RunConfig:
    """The paper's multi-task model: both tree encoders at their defaults."""
    return RunConfig(
        stage="train",
        data=str(data_path),
        structure=EncoderConfig(),
        pose=EncoderConfig(target="pose"),
        batch_size=batch_size,
        **changes,
    )


def setup(data_path: Path) -> tuple[Samples, nn.Module]:
    data = load_dataset(data_path)
    config = paper_model(data_path, 4096)
    return Samples(config, data, StructureTable(data.trees)), build_model(config)


#: Variants by name: (label, how its passes run).
VARIANTS = {
    "fused": "(a) robot-embed",
    "modules": "(a0) robot-embed, passes module by module (before)",
    "pyg": "(b) PyG MessagePassing",
}


def variant(model: nn.Module, name: str, compiled: bool) -> nn.Module:
    net = to_pyg(model) if name == "pyg" else model
    return torch.compile(net, dynamic=True) if compiled else net


def passes(name: str) -> contextlib.AbstractContextManager:
    return module_by_module() if name == "modules" else contextlib.nullcontext()


def time_all_batches(
    net: nn.Module, samples: Samples, name: str, rank: int = 0, world: int = 1
) -> dict[int, tuple[float, float]]:
    with passes(name):
        return {b: time_batched(net, samples, b, rank, world) for b in BATCHES}


def ddp_rank(
    rank: int,
    world: int,
    args: argparse.Namespace,
    name: str,
    compiled: bool,
    result: torch.multiprocessing.SimpleQueue,
) -> None:
    """One DDP rank on one thread: the way to use both cores for small-op training."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(args.port))
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    dist.init_process_group("gloo", rank=rank, world_size=world)
    samples, model = setup(args.data)
    net = nn.parallel.DistributedDataParallel(variant(model, name, False))
    net = torch.compile(net, dynamic=True) if compiled else net
    speeds = time_all_batches(net, samples, name, rank, world)
    if rank == 0:
        result.put(speeds)
    # Let gloo's worker threads retire their last work before DDP's reducer goes: freeing
    # it with work in flight can deadlock on the GIL at exit.
    dist.barrier()
    del net
    dist.destroy_process_group()


def time_ddp(args: argparse.Namespace, name: str, compiled: bool) -> dict:
    context = torch.multiprocessing.get_context("spawn")
    result = context.SimpleQueue()
    torch.multiprocessing.start_processes(
        ddp_rank, args=(2, args, name, compiled, result), nprocs=2, start_method="spawn"
    )
    return result.get()


def time_edge_loop(model: nn.Module, samples: Samples, count: int) -> float:
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    start = time.perf_counter()
    for i in range(count):
        loss = edge_loop_forward(model, samples, int(samples.train[i]))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return count / (time.perf_counter() - start)


def profile_summary(model: nn.Module, samples: Samples, batch: int = 4096) -> None:
    """Ops per training step and the five that take the most time (self CPU); the share
    of the step inside the fused tree passes, forward and backward."""
    from torch.profiler import ProfilerActivity, profile

    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, fused=True)
    order = shuffled(samples)
    steps = 5
    train_step(model, optimizer, samples, order[:batch], 0)  # warm-up, outside the profile
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for i in range(1, steps + 1):
            train_step(model, optimizer, samples, order[i * batch : (i + 1) * batch], i)
    events = [e for e in prof.key_averages() if e.key.startswith("aten::")]
    total = sum(e.self_cpu_time_total for e in prof.key_averages())
    passes = sum(e.cpu_time_total for e in prof.key_averages() if e.key.startswith("Fused"))
    print(
        f"profile, batch {batch}: {sum(e.count for e in events) / steps:,.0f} aten ops "
        f"per step, {total / steps / 1e3:.1f} ms of profiled CPU time per step, "
        f"{passes / total:.0%} of it in the tree passes; top 5:"
    )
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[:5]:
        share = e.self_cpu_time_total / total
        print(
            f"  {e.key:28s} {e.self_cpu_time_total / steps / 1e3:6.2f} ms/step ({share:4.0%}), "
            f"{e.count / steps:6.0f} calls"
        )


def paper_epoch(path: Path) -> None:
    if not (path / "manifest.json").exists():
        print(f"generating the paper-scale dataset into {path} ...")
        paper = PRESETS["paper"]
        sizes = {
            "robots_per_joint": paper.robots_per_size,
            "poses_per_robot": paper.poses_per_robot,
        }
        generate_dataset(path, GenerateConfig(**sizes), workers=2)
    data = load_dataset(path)
    config = paper_model(path, 4096, epochs=1, checkpoint_every=10**9)
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        train(config, Path(out) / "run", data=data, progress=True)
        seconds = time.perf_counter() - start
    n = int(data.pose_indices("train", "train").numel())
    print(
        f"paper scale: one epoch of {n:,} poses in {seconds:.0f} s ({n / seconds:,.0f} samples/s)"
    )


#: The spatial rows' batch sizes: the preset's, and 4x it (what stays fixed per step).
SPATIAL_BATCHES = (512, 2048)


def spatial_rows(path: Path) -> None:
    """The spatial preset's tree model (its encoders, heads and losses; encoders not
    pretrained: the speed is the same) on a spatial-family dataset, generated if missing."""
    if not (path / "manifest.json").exists():
        print(f"generating a spatial-family dataset into {path} ...")
        generated = GenerateConfig(family="spatial", robots_per_joint=20, poses_per_robot=500)
        generate_dataset(path, generated, workers=2)
    preset = PRESETS["spatial"]
    config = plan(preset, path, path / "runs", 0, read_manifest(path))["train-tree"]
    config = replace(config, structure_encoder_run=None, pose_encoder_run=None)
    data = load_dataset(path)
    samples = Samples(config, data, StructureTable(data.trees))
    model = build_model(config)
    model.weights = (config.w_fk, config.w_ik)
    speeds = {b: time_batched(model, samples, b)[0] for b in SPATIAL_BATCHES}
    cells = ", ".join(f"{b}: {v:,.0f}" for b, v in speeds.items())
    small, large = SPATIAL_BATCHES
    per_step = {b: b / v * 1e3 for b, v in speeds.items()}
    fixed = (large * per_step[small] - small * per_step[large]) / (large - small)
    print(
        f"spatial tree model (the spatial preset's), eager, 1 process: {cells} samples/s; "
        f"a step of {small} takes {per_step[small]:.1f} ms, of {large} {per_step[large]:.1f} ms: "
        f"about {fixed:.1f} ms per step do not grow with the batch"
    )
    profile_summary(model, samples, batch=small)


def check_agreement(model: nn.Module, samples: Samples) -> None:
    """Every variant's loss on the same batch, before any timing."""
    pyg = to_pyg(model)
    probe = samples.inputs(samples.train[:256], 0, torch.device("cpu"))
    ours_loss, pyg_loss = model(*probe)[0], pyg(*probe)[0]
    with module_by_module():
        modules_loss = model(*probe)[0]
    loop_loss = edge_loop_forward(model, samples, int(samples.train[0]))
    single = model(*samples.inputs(samples.train[:1], 0, torch.device("cpu")))[0]
    torch.testing.assert_close(modules_loss, ours_loss)
    torch.testing.assert_close(pyg_loss, ours_loss)
    torch.testing.assert_close(loop_loss, single)
    print(
        f"check: (a), (a0) and (b) losses agree ({ours_loss.item():.6f}); (c) agrees on one sample"
    )


def positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a count >= 1, got {value}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data/quick"))
    parser.add_argument(
        "--loop-samples", type=positive, default=30, help="samples the edge loop times"
    )
    parser.add_argument("--port", type=int, default=29517, help="for the 2-rank DDP rows")
    parser.add_argument(
        "--paper-data",
        type=Path,
        default=None,
        help="also time one paper-scale epoch (generated here if missing)",
    )
    parser.add_argument(
        "--spatial-data",
        type=Path,
        default=None,
        help="also time the spatial preset's tree model on this spatial dataset "
        "(generated here if missing)",
    )
    args = parser.parse_args()
    torch.set_flush_denormal(True)
    samples, model = setup(args.data)
    check_agreement(model, samples)
    threads = torch.get_num_threads()
    rows: dict[str, dict[int, tuple[float, float]]] = {}
    plan = [("fused", c, d) for c in (False, True) for d in (False, True)]
    plan += [("modules", False, False), ("modules", False, True)]
    plan += [("pyg", False, False), ("pyg", True, False), ("pyg", False, True)]
    for name, compiled, ddp in plan:
        mode = "compiled" if compiled else "eager"
        where = "2 DDP ranks x 1 thread" if ddp else f"1 process x {threads} threads"
        label = f"{VARIANTS[name]}, {mode}, {where}"
        if ddp:
            rows[label] = time_ddp(args, name, compiled)
        else:
            fresh = setup(args.data)[1]
            rows[label] = time_all_batches(variant(fresh, name, compiled), samples, name)
        speeds = ", ".join(f"{b}: {v[0]:,.0f}" for b, v in rows[label].items())
        print(f"{label}: {speeds} samples/s", flush=True)
    c = time_edge_loop(model, samples, args.loop_samples)
    print("\nsamples/s by batch size (warm-up seconds of the first size in brackets)")
    print(f"{'':72s}" + "".join(f"{b:>10,}" for b in BATCHES))
    for label, speeds in rows.items():
        warm = next(iter(speeds.values()))[1]
        cells = "".join(f"{v[0]:10,.0f}" for v in speeds.values())
        print(f"{label:64s} [{warm:4.0f} s]{cells}")
    print(f"{'(c) batch-1 edge loop':72s}{c:10,.0f}")
    a, a0 = "(a) robot-embed, ", "(a0) robot-embed, passes module by module (before), "
    b = "(b) PyG MessagePassing, "
    print()
    for suffix in ("eager, 1 process", "compiled, 1 process", "eager, 2 DDP"):
        ours = next(k for k in rows if k.startswith(a + suffix))
        theirs = next(k for k in rows if k.startswith(b + suffix))
        ratios = "  ".join(f"{n}: {rows[ours][n][0] / rows[theirs][n][0]:.1f}x" for n in BATCHES)
        print(f"a/b ({suffix}): {ratios}")
    for suffix in ("eager, 1 process", "eager, 2 DDP"):
        ours = next(k for k in rows if k.startswith(a + suffix))
        before = next(k for k in rows if k.startswith(a0 + suffix))
        ratios = "  ".join(f"{n}: {rows[ours][n][0] / rows[before][n][0]:.2f}x" for n in BATCHES)
        print(f"a/a0, fused vs module by module ({suffix}): {ratios}")
    best = max(v[4096][0] for k, v in rows.items() if k.startswith(a))
    print(f"best a at 4096 / c = {best / c:,.0f}x")
    print()
    profile_summary(setup(args.data)[1], samples)
    if args.paper_data is not None:
        paper_epoch(args.paper_data)
    if args.spatial_data is not None:
        spatial_rows(args.spatial_data)


if __name__ == "__main__":
    main()
