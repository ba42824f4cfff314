import csv
import dataclasses
import json

import pytest
import torch
from safetensors.torch import load_file

from robot_embed.config.models import EncoderConfig
from robot_embed.config.training import RunConfig
from robot_embed.models.message_passing import module_by_module
from robot_embed.training import train


def _pretrain(data, **changes):
    config = RunConfig(
        stage="pretrain",
        data=str(data),
        pose=EncoderConfig(target="pose"),
        task="fb",
        steps=12,
        batch_size=32,
        lr=1e-3,
        checkpoint_every=5,
        eval_samples=64,
    )
    return dataclasses.replace(config, **changes)


def _mtl(data, **changes):
    config = RunConfig(
        stage="train",
        data=str(data),
        structure=EncoderConfig(),
        pose=EncoderConfig(target="pose"),
        steps=10,
        batch_size=32,
        lr=1e-3,
        eval_samples=64,
        ik_loss="both",
    )
    return dataclasses.replace(config, **changes)


def _weights(run):
    return load_file(str(run / "checkpoint" / "model.safetensors"))


def _cosine(data):
    return _mtl(data, lr_schedule="cosine")


@pytest.mark.parametrize("make", [_pretrain, _mtl, _cosine])
def test_interrupted_run_resumes_to_the_same_weights(tmp_path, tiny_dataset, make):
    config = make(tiny_dataset)
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(config, straight, progress=False)
    train(config, resumed, progress=False, stop_after=7)
    state = json.loads((resumed / "checkpoint" / "state.json").read_text())
    assert state["step"] == 7
    train(config, resumed, resume=True, progress=False)
    a, b = _weights(straight), _weights(resumed)
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key  # bit-identical, not merely close
    with (resumed / "metrics.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    train_steps = [int(r["step"]) for r in rows if r["split"] == "train" and r["metric"] == "loss"]
    assert train_steps == sorted(set(train_steps))  # nothing logged twice


def test_existing_run_needs_resume_and_same_flags(tmp_path, tiny_dataset):
    config = _pretrain(tiny_dataset, steps=2)
    train(config, tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="pass --resume"):
        train(config, tmp_path / "r", progress=False)
    with pytest.raises(ValueError, match="differs in: lr"):
        train(dataclasses.replace(config, lr=0.5), tmp_path / "r", resume=True, progress=False)
    saved = json.loads((tmp_path / "r" / "config.json").read_text())
    assert len(saved["data_id"]) == 64  # the run knows its data: the manifest's sha256


def test_checkpoint_of_another_model_is_refused(tmp_path, tiny_dataset):
    from robot_embed import load_run

    run = tmp_path / "r"
    train(_pretrain(tiny_dataset, steps=2), run, progress=False)
    saved = json.loads((run / "config.json").read_text())
    saved["pose"]["hidden_dim"] = 16
    (run / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="does not match the model"):
        load_run(run)


def test_pretrained_encoders_initialise_multitask(tmp_path, tiny_dataset):
    pre = tmp_path / "pre"
    train(_pretrain(tiny_dataset, task="ed", steps=3), pre, progress=False)
    config = _mtl(tiny_dataset, pose_encoder_run=str(pre), freeze_encoders=True, steps=3)
    train(config, tmp_path / "mtl", progress=False)
    before, after = _weights(pre), _weights(tmp_path / "mtl")
    for key, value in before.items():
        if key.startswith("encoder."):
            torch.testing.assert_close(after["pose_encoder." + key[len("encoder.") :]], value)
        if key.startswith("decoder."):  # ED's decoder seeds the IK pose decoder
            assert ("pose_decoder." + key[len("decoder.") :]) in after
    wrong = _mtl(tiny_dataset, structure_encoder_run=str(pre))
    with pytest.raises(ValueError, match="not a pretraining run of this structure encoder"):
        train(wrong, tmp_path / "bad", progress=False)


def test_initial_loss_weights(tmp_path, tiny_dataset):
    train(_mtl(tiny_dataset, loss_weights="initial", steps=2), tmp_path / "r", progress=False)
    state = json.loads((tmp_path / "r" / "checkpoint" / "state.json").read_text())
    assert state["weights"] != [5.0, 0.5] and all(w > 0 for w in state["weights"])


def test_logs_and_tensorboard(tmp_path, tiny_dataset):
    train(_pretrain(tiny_dataset, steps=20, checkpoint_every=100), tmp_path / "r", progress=False)
    with (tmp_path / "r" / "metrics.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert {r["split"] for r in rows} == {"train", "test"}
    assert any(
        p.name.startswith("events.out.tfevents") for p in (tmp_path / "r" / "tensorboard").iterdir()
    )


def test_cosine_schedule():
    from robot_embed.training.loop import learning_rate

    config = _mtl("unused", lr_schedule="cosine", lr=1e-3)
    assert learning_rate(config, 0, 100) == 1e-3
    assert learning_rate(config, 50, 100) == pytest.approx(5e-4)
    assert learning_rate(config, 100, 100) == pytest.approx(0.0)
    assert learning_rate(_mtl("unused"), 50, 100) == 1e-3


def test_compiled_steps_train_the_same_model(tmp_path, tiny_dataset):
    """torch.compile changes the speed, not the result (up to float reassociation)."""
    config = _mtl(tiny_dataset, steps=2)  # each step's new batch shape is a compilation
    train(config, tmp_path / "eager", progress=False)
    train(config, tmp_path / "compiled", progress=False, compile=True)
    eager, compiled = _weights(tmp_path / "eager"), _weights(tmp_path / "compiled")
    assert eager.keys() == compiled.keys()
    for key in eager:
        torch.testing.assert_close(compiled[key], eager[key], atol=1e-5, rtol=1e-4)
    assert not torch.equal(eager["fk_head.0.weight"], _weights_at_init(config)["fk_head.0.weight"])


def _weights_at_init(config):
    from robot_embed.models.build import build_model

    return build_model(config).state_dict()


def test_optimizer_state_is_safetensors_and_json(tmp_path, tiny_dataset):
    run = tmp_path / "r"
    train(_mtl(tiny_dataset, steps=2), run, progress=False)
    names = sorted(p.name for p in (run / "checkpoint").iterdir())
    assert names == ["model.safetensors", "optimizer.json", "optimizer.safetensors", "state.json"]
    tensors = load_file(str(run / "checkpoint" / "optimizer.safetensors"))
    assert "rng.torch" in tensors and any(k.endswith(".exp_avg") for k in tensors)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("lr", float("nan"), "--lr"),
        ("lr", float("inf"), "--lr"),
        ("w_fk", float("nan"), "--w-fk"),
        ("w_ik", -1.0, "--w-ik"),
        ("batch_size", 0, "--batch-size"),
        ("steps", 0, "--steps"),
    ],
)
def test_run_config_validation(tiny_dataset, field, value, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(_mtl(tiny_dataset), **{field: value})


def test_fused_passes_learn_what_module_by_module_passes_learn(tmp_path, tiny_dataset):
    """The same seed gives the same batches, and the one-node passes give the losses of
    the module-by-module ones, step by step, for 40 steps of multi-task training."""
    config = _mtl(tiny_dataset, steps=40, ik_loss="angles")

    def losses(out):
        seen = []
        train(config, out, progress=False, on_step=lambda step, m: seen.append(m["loss"]))
        return torch.tensor(seen, dtype=torch.float64)

    fused = losses(tmp_path / "fused")
    with module_by_module():
        reference = losses(tmp_path / "reference")
    assert fused.shape == (40,)
    assert not torch.equal(fused[0], fused[-1])
    torch.testing.assert_close(fused, reference, rtol=1e-4, atol=1e-6)


def test_fused_adam_matches_foreach_adam():
    """The training loop's one-kernel Adam takes the steps of the per-tensor one."""
    torch.manual_seed(0)
    shapes = [(8, 8), (8,), (8, 16), (3,)]
    start = [torch.randn(s) for s in shapes]
    runs = []
    for options in ({"fused": True}, {"foreach": True}):
        params = [torch.nn.Parameter(p.clone()) for p in start]
        optimizer = torch.optim.Adam(params, lr=1e-3, **options)
        generator = torch.Generator().manual_seed(1)
        for _ in range(40):
            for p in params:
                p.grad = torch.randn(p.shape, generator=generator)
            optimizer.step()
        runs.append(params)
    for fused, foreach, before in zip(*runs, start, strict=True):
        assert (fused.detach() - before).abs().max() > 1e-3  # it moved
        torch.testing.assert_close(fused.detach(), foreach.detach())


def test_features_of_the_other_layout_are_refused(tmp_path, tiny_dataset, spatial_dataset):
    """A planar dataset trains the paper's features and a spatial one spatial features;
    the other way round is one line naming the flag, before anything is written."""
    from robot_embed.errors import InputError

    spatial = EncoderConfig(features="spatial", max_nodes=16)
    planar = _mtl(tiny_dataset, structure=spatial, pose=dataclasses.replace(spatial, target="pose"))
    with pytest.raises(InputError, match="planar dataset: train it with --features paper"):
        train(planar, tmp_path / "planar")
    paper = EncoderConfig(max_nodes=16)
    mixed = _mtl(spatial_dataset, structure=paper, pose=dataclasses.replace(paper, target="pose"))
    with pytest.raises(InputError, match="spatial dataset: train it with --features spatial"):
        train(mixed, tmp_path / "spatial")
    assert not any(tmp_path.iterdir())
