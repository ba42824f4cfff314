"""One training loop for every objective: config → data → model → loop (nanoGPT's order).

The data order is a permutation drawn per epoch from the seed, and the FB blanks are drawn
from a generator seeded by the step, so a run resumed from its checkpoint at step k sees
exactly the batches it would have seen: it ends with the same weights as a run that was
never stopped. Under ``torchrun`` each rank takes its slice of every global batch and
DDP averages the gradients; rank 0 alone writes.
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.distributed as dist
from torch import Tensor, nn
from tqdm import tqdm

from robot_embed.batching.tree_batch import StructureTable, TreeBatch
from robot_embed.config.models import LAYOUT_FEATURES
from robot_embed.config.training import RunConfig
from robot_embed.data.dataset import RobotDataset, load_dataset
from robot_embed.data.schema import manifest_id
from robot_embed.errors import InputError, check_same_settings
from robot_embed.io import atomic_write, atomic_write_json
from robot_embed.kinematics.fk import quaternion_to_matrix
from robot_embed.models.build import build_model, default_device
from robot_embed.models.heads import EETargets
from robot_embed.models.multitask import MultiTaskModel
from robot_embed.models.objectives import pick_blanks
from robot_embed.models.pretraining import ReconstructionModel
from robot_embed.seeds import stream_seed
from robot_embed.training.checkpoint import (
    has_checkpoint,
    load_training_state,
    load_weights,
    save_checkpoint,
)
from robot_embed.training.config import read_run_config
from robot_embed.training.interrupt import deferred_interrupts

METRICS_CSV = "metrics.csv"


def check_features(config: RunConfig, data: RobotDataset) -> None:
    """Multi-task heads need their kind of data: planar features predict a planar EE,
    spatial ones every EE's pose, which only spatial datasets store."""
    if config.stage != "train" or config.structure is None:
        return
    features = LAYOUT_FEATURES[data.layout]
    if config.structure.features != features:
        raise InputError(
            f"{data.path} is a {data.layout} dataset: train it with --features {features}"
        )
    most = int(data.n_ee.max())
    slotted = features != "paper" and config.structure.kind == "mlp"  # a slot per EE
    if slotted and most > config.max_end_effectors:
        raise InputError(
            f"{data.path} has robots with {most} end effectors; the MLP baseline was given "
            f"{config.max_end_effectors} slots (--max-end-effectors)"
        )


def load_pretrained(model: nn.Module, config: RunConfig) -> None:
    """Initialise every weight from ``config.init_run`` (fine-tuning), or the encoders (and,
    from a pose ED run whose decoder fits, the pose decoder) from pretraining runs."""
    if config.init_run is not None:
        trained = read_run_config(config.init_run)
        mine, theirs = config.settings(), trained.settings()
        same = ("stage", "structure", "pose", "max_end_effectors", "ik_hypotheses")
        same += ("passive_head", "fk_features")
        if trained.stage != "train" or any(mine[k] != theirs[k] for k in same):
            raise InputError(
                f"--init {config.init_run} is not a `robot-embed train` run of this architecture; "
                "fine-tune with the encoder flags it was trained with"
            )
        load_weights(Path(config.init_run), model)
    for which, run in (
        ("structure", config.structure_encoder_run),
        ("pose", config.pose_encoder_run),
    ):
        if run is None:
            continue
        pre = read_run_config(run)
        wanted = getattr(config, which)
        if pre.stage != "pretrain" or pre.encoder != wanted:
            raise InputError(
                f"{run} is not a pretraining run of this {which} encoder "
                f"(it has {pre.encoder if pre.stage == 'pretrain' else pre.stage}); "
                f"pass a `robot-embed pretrain --target {wanted.target}` run"
            )
        source = ReconstructionModel(pre.encoder, pre.task)
        load_weights(Path(run), source)
        getattr(model, f"{which}_encoder").load_state_dict(source.encoder.state_dict())
        decoder = model.pose_decoder.state_dict()
        if which == "pose" and pre.task == "ed":
            pretrained = source.decoder.state_dict()
            if all(pretrained[k].shape == v.shape for k, v in decoder.items() if k in pretrained):
                model.pose_decoder.load_state_dict(pretrained)
    if config.freeze_encoders:
        for encoder in (model.structure_encoder, model.pose_encoder):
            encoder.requires_grad_(False)


class Samples:
    """What a run trains and evaluates on, and how indices become model inputs.

    Structure pretraining samples robots (held-out robots are its test set); pose
    pretraining and multi-task training sample poses of the robots seen in training (the
    8:2 pose split is their test set). Robots held out entirely are for evaluation.
    """

    def __init__(self, config: RunConfig, data: RobotDataset, table: StructureTable) -> None:
        self.config, self.data, self.table = config, data, table
        self.by_structure = config.stage == "pretrain" and config.encoder.target == "structure"
        if self.by_structure:
            train = torch.nonzero(~data.structure_test).squeeze(-1)
            test = torch.nonzero(data.structure_test).squeeze(-1)
            self.test = test if test.numel() else train
        else:
            train = data.pose_indices("train", "train")
            test = data.pose_indices("test", "train")
            pick = torch.randperm(
                test.numel(), generator=torch.Generator().manual_seed(config.seed)
            )
            self.test = test[pick[: config.eval_samples]]
        if train.numel() == 0:
            raise InputError(f"{data.path} has no training samples for this run")
        self.train = train

    def inputs(self, index: Tensor, step: int, device: torch.device) -> tuple:
        """The arguments of ``model(...)`` for the samples ``index``."""
        config, table, data = self.config, self.table, self.data
        if self.by_structure:
            key = config.encoder.feature_key
            batch = table.batch(index, key).to(device)
            return (batch, self._blanks(batch, key, step))
        structure = data.pose_structure[index]
        angles = data.joint_angles[index]
        if config.stage == "pretrain":
            key = config.encoder.feature_key
            batch = table.batch(structure, key, angles).to(device)
            return (batch, self._blanks(batch, key, step))
        assert config.pose is not None
        unique, inverse = torch.unique(structure, return_inverse=True)
        assert config.structure is not None
        structures = table.batch(unique, config.structure.feature_key).to(device)
        poses = table.batch(structure, config.pose.feature_key, angles)
        return (
            structures,
            inverse.to(device),
            poses.to(device),
            poses.flat.node_positions(angles).to(device),
            self._ee_targets(index, poses, step).to(device),
        )

    def _ee_targets(self, index: Tensor, poses: TreeBatch, step: int) -> EETargets:
        """Every EE's stored pose as its target, flat; the orientation kept on half the
        trees (drawn from a generator seeded by the step), so IK learns both modes. A
        planar dataset stores each robot's primary EE's position (z = 0): its target."""
        data = self.data
        if data.ee_quaternion is None:
            rotation = torch.eye(3).expand(index.numel(), 3, 3)
            no = torch.zeros(index.numel(), dtype=torch.bool)
            return EETargets(data.ee_position[index, 0], rotation, no)
        graph, rank = poses.flat.ee_graph, poses.flat.ee_rank
        rows = index[graph]
        position = data.ee_position[rows, rank]
        rotation = quaternion_to_matrix(data.ee_quaternion[rows, rank])
        generator = torch.Generator().manual_seed(stream_seed(self.config.seed, "blanks", step))
        keep = torch.rand(poses.flat.num_graphs, generator=generator) < 0.5
        return EETargets(position, rotation, keep[graph])

    def _blanks(self, batch: TreeBatch, target: str, step: int) -> Tensor | None:
        """FB's hidden node per tree, drawn from a generator seeded by the step."""
        if self.config.task != "fb":
            return None
        generator = torch.Generator().manual_seed(stream_seed(self.config.seed, "blanks", step))
        return pick_blanks(batch, target, generator)


def epoch_order(n: int, seed: int, epoch: int) -> Tensor:
    return torch.randperm(
        n, generator=torch.Generator().manual_seed(stream_seed(seed, "epoch", epoch))
    )


@torch.no_grad()
def evaluate_samples(
    model: nn.Module, samples: Samples, index: Tensor, batch_size: int, device: torch.device
) -> dict[str, float]:
    """Sample-weighted mean of each metric over ``index``."""
    model.eval()
    totals: dict[str, float] = {}
    for start in range(0, index.numel(), batch_size):
        chunk = index[start : start + batch_size]
        _, metrics = model(*samples.inputs(chunk, 0, device))
        for key, value in metrics.items():
            totals[key] = totals.get(key, 0.0) + value * chunk.numel()
    model.train()
    return {key: value / index.numel() for key, value in totals.items()}


class MetricLog:
    """``RUN/metrics.csv`` (long format) and TensorBoard, trimmed to the checkpoint on resume."""

    def __init__(self, run: Path, start_step: int, enabled: bool) -> None:
        self.enabled = enabled
        if not enabled:
            return
        path = run / METRICS_CSV
        rows: list[list[str]] = []
        if path.exists():
            with path.open() as handle:
                rows = [r for r in csv.reader(handle)][1:]
        kept = [r for r in rows if int(r[0]) <= start_step]

        def write(tmp: Path) -> None:
            with tmp.open("w", newline="") as handle:
                writer = csv.writer(handle)
                writer.writerow(["step", "epoch", "split", "metric", "value"])
                writer.writerows(kept)

        atomic_write(path, write)
        self.handle = path.open("a", newline="")
        self.writer = csv.writer(self.handle)
        from torch.utils.tensorboard import SummaryWriter

        self.board = SummaryWriter(str(run / "tensorboard"), purge_step=start_step or None)

    def log(self, step: int, epoch: int, split: str, metrics: dict[str, float]) -> None:
        if not self.enabled:
            return
        for key, value in metrics.items():
            self.writer.writerow([step, epoch, split, key, f"{value:.8g}"])
            self.board.add_scalar(f"{split}/{key}", value, step)
        self.handle.flush()

    def close(self) -> None:
        if self.enabled:
            self.handle.close()
            self.board.close()


def _distributed() -> tuple[int, int]:
    """(rank, world size); starts the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def prepare_run(out: Path, config: RunConfig, resume: bool) -> None:
    """Refuse to overwrite another run; check that a resumed run has the same config and
    the same data (``config.data_id``)."""
    if (out / "config.json").exists():
        saved = read_run_config(out)
        if not resume:
            raise InputError(
                f"{out} already holds a run; pass --resume to continue it or choose another --out"
            )
        check_same_settings(
            out,
            config.settings(),
            saved.settings(),
            "started",
            "resume with the same flags or choose another --out",
        )
        if saved.data_id != config.data_id:
            raise InputError(
                f"{out} was trained on another dataset (manifest sha256 "
                f"{str(saved.data_id)[:12]}…, {config.data} has {str(config.data_id)[:12]}…); "
                "resume it with the data it was trained on, or choose another --out"
            )
    elif out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out} exists and is not a robot-embed run; choose another --out")


def train(
    config: RunConfig,
    out: str | Path,
    resume: bool = False,
    device: torch.device | None = None,
    stop_after: int | None = None,
    progress: bool = True,
    data: RobotDataset | None = None,
    on_step: Callable[[int, dict[str, float]], None] | None = None,
    compile: bool = False,
) -> dict:
    """Train ``config`` into run directory ``out``; returns the final test metrics.

    ``compile`` runs the training steps through ``torch.compile`` (a C++ compiler is
    needed; evaluation stays eager). It changes speed, not the run's config. Since the
    tree passes are fused by hand it no longer pays on the CPU: the graph breaks at each
    pass and at the metrics, and eager is faster on 2 cores (``bench_train.py``).

    ``stop_after`` ends this call after that many steps with a checkpoint, as an
    interruption would (resume with ``resume=True``).
    """
    out = Path(out)
    torch.set_flush_denormal(True)  # Adam's tiny second moments crawl as CPU denormals
    rank, world = _distributed()
    writer = rank == 0
    device = device or default_device()
    # Everything that can refuse the input runs before the run directory is written.
    data = data or load_dataset(config.data)
    config = config.with_data_id(manifest_id(data.path))
    check_features(config, data)
    if writer:
        prepare_run(out, config, resume)
    table = StructureTable(data.trees)
    samples = Samples(config, data, table)
    model = build_model(config)
    state = {"step": 0, "weights": [config.w_fk, config.w_ik], "wall_seconds": 0.0}
    fresh = not (resume and has_checkpoint(out))
    if fresh and isinstance(model, MultiTaskModel):
        load_pretrained(model, config)
    elif not fresh:
        state = load_weights(out, model)
    if writer:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out / "config.json", config.to_json())
    model.to(device)
    parameters = [p for p in model.parameters() if p.requires_grad]
    # One kernel for every parameter (122 tensors in the paper's model): 0.5 ms a step
    # instead of 1.4 ms on 2 cores; the same update up to float rounding.
    optimizer = torch.optim.Adam(parameters, lr=config.lr, fused=True)
    if not fresh:
        load_training_state(out, optimizer)
    if isinstance(model, MultiTaskModel):
        if fresh and config.loss_weights == "initial":
            state["weights"] = _initial_weights(model, samples, device)
        model.weights = tuple(state["weights"])
    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(model)
    if compile:
        net = torch.compile(net, dynamic=True)
    per_epoch = math.ceil(samples.train.numel() / config.batch_size)
    total = config.steps or config.epochs * per_epoch
    # Score the test set at each epoch's end, and often enough for a learning curve.
    eval_every = min(per_epoch, max(1, total // 20))
    start = int(state["step"])
    end = total if stop_after is None else min(total, start + stop_after)
    log = MetricLog(out, start, writer)
    began = time.perf_counter() - float(state.get("wall_seconds", 0.0))
    bar = tqdm(
        total=total,
        initial=start,
        desc=f"{config.stage} {_label(config)}",
        disable=True if not (progress and writer) else None,  # None: on a terminal only
        unit="step",
    )
    last: dict[str, float] = {}
    order, order_epoch = None, -1
    with deferred_interrupts() as interrupted:
        for step in range(start, end):
            epoch, position = divmod(step, per_epoch)
            if epoch != order_epoch:
                order, order_epoch = epoch_order(samples.train.numel(), config.seed, epoch), epoch
            assert order is not None
            index = samples.train[
                order[position * config.batch_size : (position + 1) * config.batch_size]
            ]
            index = index[rank::world]
            for group in optimizer.param_groups:  # a function of the step: resumes exactly
                group["lr"] = learning_rate(config, step, total)
            loss, metrics = net(*samples.inputs(index, step, device))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            bar.update(1)
            bar.set_postfix(loss=f"{metrics['loss']:.4g}")
            if on_step is not None:
                on_step(step, metrics)
            done = step + 1
            epoch_end = done % per_epoch == 0 or done == total
            if done % 10 == 0 or epoch_end:
                log.log(done, epoch, "train", metrics)
            if epoch_end or done % eval_every == 0:
                last = evaluate_samples(model, samples, samples.test, config.batch_size, device)
                log.log(done, epoch, "test", last)
            stop = interrupted()
            if writer and (stop or epoch_end or done % config.checkpoint_every == 0 or done == end):
                state.update(step=done, wall_seconds=time.perf_counter() - began)
                save_checkpoint(out, model, optimizer, state)
            if stop:  # the step is whole and saved: nothing is lost
                bar.close()
                log.close()
                raise KeyboardInterrupt(f"after step {done}")
    bar.close()
    log.close()
    if world > 1:
        dist.barrier()
    if not last:
        last = evaluate_samples(model, samples, samples.test, config.batch_size, device)
    return last


def learning_rate(config: RunConfig, step: int, total: int) -> float:
    """Constant (the paper), or cosine decay from ``lr`` to 0 over the run."""
    if config.lr_schedule == "constant":
        return config.lr
    return 0.5 * config.lr * (1.0 + math.cos(math.pi * step / total))


def _label(config: RunConfig) -> str:
    if config.stage == "pretrain":
        return f"{config.encoder.kind} {config.encoder.target} {config.task}"
    assert config.structure is not None
    return config.structure.kind


def _initial_weights(model: MultiTaskModel, samples: Samples, device: torch.device) -> list[float]:
    """w = 1 / initial loss of each task (the paper's "based on initial loss")."""
    index = samples.train[: samples.config.batch_size]
    with torch.no_grad():
        _, metrics = model(*samples.inputs(index, 0, device))
    ik_key = {"angles": "ik_angle_mae_rad", "ee": "ik_ee_mae_m"}.get(model.ik_loss)
    ik = metrics[ik_key] if ik_key else metrics["ik_angle_mae_rad"] + metrics["ik_ee_mae_m"]
    return [1.0 / max(metrics["fk_mae_m"], 1e-8), 1.0 / max(ik, 1e-8)]
