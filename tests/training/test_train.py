"""Training: a tiny network overfits one frame; grasp-train resumes, bitwise like an uninterrupted run;
torchrun across two nodes (two agents at one c10d rendezvous)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys

import pytest
import torch

from graspd.client.local_server import free_port
from graspd.datasets.samples import SampleConfig, SceneDataset, collate
from graspd.models.checkpoint_io import file_version, load_checkpoint, save_checkpoint
from graspd.models.config import ModelConfig
from graspd.models.network import GraspNetwork
from graspd.training.grasp_training import TrainConfig, train
from graspd.training.loop import LoopConfig, run_settings
from graspd.training.losses import grasp_losses
from graspd.training.train_cli import main as train_main

from ..conftest import tiny_model_config

TINY = tiny_model_config()


def test_tiny_network_overfits_one_frame(tiny_dataset) -> None:
    torch.manual_seed(0)
    batch = collate([SceneDataset(tiny_dataset, SampleConfig(num_points=TINY.num_points))[0]])
    net = GraspNetwork(TINY)
    optimizer = torch.optim.Adam(net.parameters(), lr=3e-3)

    def loss(seed: int) -> torch.Tensor:
        # Views are sampled in training mode: the same generator seed makes two passes comparable.
        out = net(batch["points"], generator=torch.Generator().manual_seed(seed))
        return grasp_losses(out, batch)["total"]

    before = float(loss(0).detach())
    for step in range(150):
        total = loss(step + 1)
        optimizer.zero_grad()
        total.backward()
        if step == 0:  # the losses reach every weight, the backbone's included
            silent = [name for name, p in net.named_parameters()
                      if p.grad is None or not bool(torch.isfinite(p.grad).all() and p.grad.any())]
            assert not silent, silent
        optimizer.step()
    after = float(loss(0).detach())
    # Over init seeds 0-3 the loss falls 8.8-12.2x in these 150 steps and two float orders of
    # the same network land anywhere in that spread (docs/RESULTS.md), so the bar sits below
    # it; the heads alone on a frozen backbone reach 8.5x, which is why the gradients are
    # checked above.
    assert after <= before / 6, (before, after)


def tiny_config_file(tmp_path) -> str:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(TINY.to_dict()))
    return str(path)


def test_grasp_train_resumes_and_writes_weights(tiny_dataset, tmp_path, capsys) -> None:
    out = tmp_path / "run"
    args = ["--data", str(tiny_dataset), "--config", tiny_config_file(tmp_path), "--out", str(out),
            "--batch-size", "1", "--snapshot-every", "2"]
    assert train_main([*args, "--max-steps", "1"]) == 0
    assert train_main([*args, "--max-steps", "2"]) == 2  # last.pt exists and no --resume
    assert "--resume" in capsys.readouterr().err
    assert train_main([*args, "--max-steps", "2", "--resume"]) == 0
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2]
    # A run killed after last.pt logged steps it will repeat on resume: they are dropped.
    with (out / "curves.csv").open("a") as f:
        f.write(",".join(["3"] + ["0"] * (len(rows[0]) - 1)) + "\n")
    assert train_main([*args, "--max-steps", "3", "--resume"]) == 0
    rows = list(csv.DictReader((out / "curves.csv").open()))
    assert [int(r["step"]) for r in rows] == [1, 2, 3] and float(rows[-1]["total"]) > 0
    capsys.readouterr()
    assert train_main([*args, "--max-steps", "3", "--resume"]) == 0  # at its budget: no step
    assert "3 steps" in (line := capsys.readouterr().out) and "no step run" in line and "nan" not in line
    weights = load_checkpoint(out / "tiny.pt", kind="grasp")
    assert weights["metadata"]["steps"] == 3
    assert all(v.dtype == torch.float16 for v in torch.load(out / "tiny.pt", weights_only=True)
               ["state_dict"].values() if v.is_floating_point())
    GraspNetwork(ModelConfig.from_dict(weights["config"])).load_state_dict(weights["state_dict"])
    # --snapshot-every 2 kept step 2's weights, beside the final (step 3) ones.
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["tiny-step000002.pt"]
    snapshot = load_checkpoint(out / "snapshots" / "tiny-step000002.pt", kind="grasp")
    assert snapshot["metadata"]["steps"] == 2 and snapshot["config"] == weights["config"]
    # 2 frames at batch 1: step 2 ends the first epoch (--max-steps stopped a run right there)
    assert snapshot["metadata"]["epochs_completed"] == weights["metadata"]["epochs_completed"] == 1
    state = weights["state_dict"]
    assert any(not torch.equal(snapshot["state_dict"][k], state[k]) for k in state)
    assert train_main([*args, "--max-steps", "4", "--resume", "--snapshot-every", "0"]) == 2
    assert "snapshot_every must be >= 1" in capsys.readouterr().err


def test_grasp_train_init_starts_a_run_from_given_weights(tiny_dataset, tmp_path, capsys) -> None:
    def args(out):
        return ["--data", str(tiny_dataset), "--config", tiny_config_file(tmp_path), "--out", str(out),
                "--batch-size", "1", "--max-steps", "1"]

    assert train_main(args(tmp_path / "a")) == 0
    start = tmp_path / "a" / "tiny.pt"
    # lr 1e-12: the one step leaves the parameters where --init put them.
    assert train_main([*args(tmp_path / "b"), "--init", str(start), "--lr", "1e-12", "--scale-balance"]) == 0
    a, b = (load_checkpoint(p / "tiny.pt", kind="grasp") for p in (tmp_path / "a", tmp_path / "b"))
    assert b["metadata"]["init"] == {"path": str(start), "version": file_version(start), "steps": 1}
    assert [m["metadata"]["train_config"]["scale_balanced"] for m in (a, b)] == [False, True]
    # Resumed under other settings (here the plain loss), the run is refused, named, exit 2.
    resume = [*args(tmp_path / "b")[:-1], "2", "--init", str(start), "--lr", "1e-12", "--resume"]
    assert train_main(resume) == 2
    assert "scale_balanced: True -> False" in capsys.readouterr().err
    # Resumed with its own, the run still names where it started.
    assert train_main([*resume, "--scale-balance"]) == 0
    resumed = load_checkpoint(tmp_path / "b" / "tiny.pt", kind="grasp")["metadata"]
    assert resumed["steps"] == 2 and resumed["init"] == b["metadata"]["init"]
    params = {name for name, _ in GraspNetwork(ModelConfig.from_dict(a["config"])).named_parameters()}
    for name in params:
        torch.testing.assert_close(b["state_dict"][name], a["state_dict"][name], atol=1e-6, rtol=0)
    # Class counts fixed from the data: counted once, named in the metadata; not without --scale-balance.
    prior = ["--init", str(start), "--scale-balance", "--scale-counts", "data"]
    assert train_main([*args(tmp_path / "d"), *prior]) == 0
    d = load_checkpoint(tmp_path / "d" / "tiny.pt", kind="grasp")["metadata"]
    assert d["train_config"]["scale_counts"] == "data" and sum(d["scale_class_counts"].values()) > 0
    with pytest.raises(SystemExit):
        train_main([*args(tmp_path / "e"), "--scale-counts", "data"])
    assert "--scale-counts needs --scale-balance" in capsys.readouterr().err
    resume_d = [*args(tmp_path / "d")[:-1], "2", "--resume", "--scale-balance"]
    # The counts per batch instead: refused. The starting weights moved (a committed file does
    # when newer ones ship): the same bytes resume, other bytes are refused.
    assert train_main([*resume_d, "--init", str(start)]) == 2
    assert "scale_counts: 'data' -> 'batch'" in capsys.readouterr().err
    moved = tmp_path / "moved" / "tiny.pt"
    moved.parent.mkdir()
    moved.write_bytes(start.read_bytes())
    other = tmp_path / "b" / "tiny.pt"
    assert train_main([*resume_d, "--scale-counts", "data", "--init", str(other)]) == 2
    assert f"init: {file_version(start)!r} -> {file_version(other)!r}" in capsys.readouterr().err
    assert train_main([*resume_d, "--scale-counts", "data", "--init", str(moved)]) == 0
    # A last.pt from before --scale-counts existed trained with the counts per batch.
    last = load_checkpoint(tmp_path / "b" / "last.pt", kind="grasp")
    del last["metadata"]["train_config"]["scale_counts"]
    save_checkpoint(tmp_path / "b" / "last.pt", "grasp", last["config"], last["state_dict"], last["metadata"],
                    extra=last["extra"])
    assert train_main([*resume, "--scale-balance", "--scale-counts", "data"]) == 2
    assert "scale_counts: 'batch' -> 'data'" in capsys.readouterr().err
    # Weights of another config are refused with a message, exit 2.
    assert train_main([*args(tmp_path / "c"), "--config", "gsnet-cpu", "--init", str(start)]) == 2
    assert "holds config" in capsys.readouterr().err


def test_torchrun_two_nodes_by_c10d_rendezvous_on_gloo(tiny_dataset, tmp_path) -> None:
    """Two torchrun agents, one process each, meeting at a c10d rendezvous: what two machines
    of a cluster run (docs/DEPLOY.md), here on one host."""
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    rendezvous = ["--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{free_port()}",
                  "--rdzv-id", "test"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--nproc-per-node", "1",
           *rendezvous,
           "-m", "graspd.training.train_cli", "--data", str(tiny_dataset),
           "--config", tiny_config_file(tmp_path), "--out", str(out), "--batch-size", "1", "--max-steps", "1"]
    nodes = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for _ in range(2)]
    outputs = [node.communicate(timeout=600)[0] for node in nodes]
    assert [node.returncode for node in nodes] == [0, 0], "\n".join(o[-2000:] for o in outputs)
    weights = load_checkpoint(out / "tiny.pt", kind="grasp")
    assert weights["metadata"]["world_size"] == 2 and weights["metadata"]["steps"] == 1


def test_loop_config_refuses_bad_settings_and_runs_record_their_settings_flat(tmp_path) -> None:
    for bad, reason in [({"batch_size": 0}, "batch_size must be >= 1"), ({"lr": 0.0}, "lr must be > 0"),
                        ({"lr_schedule": "cosine"}, "give max_steps"),
                        ({"snapshot_every": 0}, "snapshot_every must be >= 1")]:
        with pytest.raises(ValueError, match=reason):
            LoopConfig(epochs=1, **bad)
    loop = LoopConfig(epochs=2, max_steps=5)
    cfg = TrainConfig(tmp_path / "data", "tiny", tmp_path / "run", loop, scenes=3)
    # One flat mapping, as checkpoints have always recorded it (resume checks and model cards read it).
    assert run_settings(cfg) == {
        "data": str(tmp_path / "data"), "config_name": "tiny", "out": str(tmp_path / "run"), "epochs": 2,
        "batch_size": 4, "lr": 1e-3, "lr_schedule": "exponential", "seed": 0, "loader_workers": 0,
        "max_steps": 5, "checkpoint_every": 100, "snapshot_every": None, "log_every": 1, "device": "cpu",
        "init": None, "scenes": 3, "scale_balanced": False, "scale_counts": "batch", "camera": "realsense"}


@pytest.mark.parametrize("stop", [2, 3])  # at the end of epoch 0 and inside epoch 1
def test_resumed_training_repeats_an_uninterrupted_one(tiny_dataset, tmp_path, stop: int) -> None:
    def run(out, stops: list[int]) -> dict[str, torch.Tensor]:
        for steps in stops:
            loop = LoopConfig(epochs=3, batch_size=1, checkpoint_every=1, max_steps=steps)
            assert train(TrainConfig(tiny_dataset, tiny_config_file(tmp_path), out, loop))["steps"] == steps
        return torch.load(out / "tiny.pt", weights_only=True)["state_dict"]

    straight, resumed = run(tmp_path / "straight", [5]), run(tmp_path / "resumed", [stop, 5])
    assert straight.keys() == resumed.keys()
    assert [k for k in straight if not torch.equal(straight[k], resumed[k])] == []


def test_cosine_schedule_anneals_to_zero_and_resumes_bitwise(tiny_dataset, tmp_path, capsys) -> None:
    """--lr-schedule cosine: lr(step) = lr * (1 + cos(pi * step / max_steps)) / 2 per step; a run
    stopped at an epoch's end (--epochs 1, 2 frames) and resumed equals an uninterrupted one;
    resuming under another max_steps (the end of the schedule) is refused."""
    base = ["--data", str(tiny_dataset), "--config", tiny_config_file(tmp_path), "--batch-size", "1",
            "--lr", "0.002", "--lr-schedule", "cosine", "--max-steps", "5", "--checkpoint-every", "1"]

    def run(out, epoch_budgets: list[int]) -> dict[str, torch.Tensor]:
        for epochs in epoch_budgets:
            assert train_main([*base, "--out", str(out), "--epochs", str(epochs), "--resume"]) == 0
        return torch.load(out / "tiny.pt", weights_only=True)["state_dict"]

    straight, resumed = run(tmp_path / "straight", [3]), run(tmp_path / "resumed", [1, 3])
    assert [k for k in straight if not torch.equal(straight[k], resumed[k])] == []
    with open(tmp_path / "straight" / "curves.csv", newline="") as f:
        logged = [(int(row["step"]), float(row["lr"])) for row in csv.DictReader(f)]
    # the lr logged at a step is the one its update used
    assert logged == [(s, pytest.approx(0.001 * (1 + math.cos(math.pi * (s - 1) / 5)))) for s in range(1, 6)]
    longer = [*base[:-4], "--max-steps", "6", "--out", str(tmp_path / "resumed"), "--epochs", "3", "--resume"]
    assert train_main(longer) == 2
    assert "max_steps: 5 -> 6" in capsys.readouterr().err
    assert train_main([*base[:-4], "--out", str(tmp_path / "open")]) == 2  # nothing to anneal towards
    assert "give max_steps" in capsys.readouterr().err
