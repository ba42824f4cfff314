"""DDP: two ranks of half the global batch each train what one process of the whole batch
trains (the gradients are averaged); without the DDP wrapper the ranks would drift apart."""

import dataclasses
import subprocess
import sys

import torch
from safetensors.torch import load_file

from robot_embed.config.data import GenerateConfig
from robot_embed.config.models import EncoderConfig
from robot_embed.config.training import RunConfig
from robot_embed.data import generate_dataset
from robot_embed.training import train


def test_two_ranks_equal_one_process_of_the_same_global_batch(tmp_path):
    data = tmp_path / "data"
    # One joint count: both halves of every batch hold as many joints as each other, so
    # the mean of the two ranks' losses is the whole batch's loss.
    generate_dataset(data, GenerateConfig(joints=(3,), robots_per_joint=8, poses_per_robot=40))
    config = RunConfig(
        stage="train",
        data=str(data),
        structure=EncoderConfig(),
        pose=EncoderConfig(target="pose"),
        steps=4,
        batch_size=64,
        lr=1e-3,
        eval_samples=32,
    )
    single = tmp_path / "single"
    train(config, single, progress=False)
    command = [
        sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
        "--master-port", "29544",
        "-m", "robot_embed", "train", "--data", str(data), "--out", str(tmp_path / "ddp"),
        "--steps", "4", "--batch-size", "64", "--lr", "1e-3", "--eval-samples", "32",
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    a = load_file(str(single / "checkpoint" / "model.safetensors"))
    b = load_file(str(tmp_path / "ddp" / "checkpoint" / "model.safetensors"))
    assert a.keys() == b.keys()
    moved = dataclasses.replace(config)  # the weights did change from their initialisation
    from robot_embed.models.build import build_model

    init = build_model(moved).state_dict()
    assert not torch.equal(a["fk_head.0.weight"], init["fk_head.0.weight"])
    for key in a:
        torch.testing.assert_close(b[key], a[key], atol=2e-5, rtol=1e-4)
