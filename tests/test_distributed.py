"""Data-parallel training: the single-process defaults of `avatardyn_models.distributed`, and
the DTG and GGD trainers under `torchrun --nproc-per-node 2` (gloo, CPU) — against one
process with the same global batch, rank-0-only files, and resuming in one process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from avatardyn_models.distributed import (
    DistInfo,
    all_gather,
    all_reduce_mean,
    any_rank,
    init_distributed,
    rank_seed,
    rank_slice,
    shard,
    unwrap,
    wrap_ddp,
)

REPO = Path(__file__).resolve().parents[1]
DTG_TINY = {"resolution": 16, "patch": 1, "channels": [8, 16, 32], "heads": 2, "latent_scale": 0.05}
DTG_CFG = dict(backbone_config=DTG_TINY, window=3, steps=6, lr=1e-3, warmup=1, log_every=1,
               checkpoint_every=100, sample_every=0, jitter=0.05)
GGD_TINY = dict(resolution=32, base_channels=32, channel_mults=[1, 2])
# Step 1 sees the same weights and the same two samples either way: only the summation
# order of the loss differs (float32, ~1e-7). Afterwards two ranks sum their gradients in
# gloo's all-reduce while one process sums the two samples inside each layer's backward;
# Adam's first updates are ≈ lr·g/|g|, so float noise in the many near-zero gradients of
# the zero-initialised network becomes O(lr) weight differences: CPU training is only
# reproducible to a few 1e-3 here (measured over these 6 steps: the same 2-rank job twice
# differs by up to 0.3%, one process on 1 vs 2 threads by up to 0.8%, 2 ranks vs 1 process
# by up to 0.5%; a 2-rank run without gradient sync by up to 1.7%, so the trajectory alone
# cannot tell that apart: the sync is checked exactly, both ranks end with equal weights).
FIRST_STEP_RTOL = 1e-6
LOSS_RTOL = 0.02
# The DTG's CPU training is not bit-reproducible even in one process (two runs from scratch of
# DTG_CFG differ by a few % after 4 steps, with deterministic algorithms on and one
# thread), so its trajectories are compared at about twice that spread.
DTG_LOSS_RTOL = 0.07

WORKER = textwrap.dedent("""
    import json, os, sys, warnings
    from pathlib import Path
    import torch.distributed as dist
    from avatardyn_models.dtg import train as dtg_train
    from avatardyn_models.ggd import model as ggd_model, train as ggd_train
    from avatardyn_models.ggd.data import GGDSource
    from avatardyn_models.ggd.model import GGDConfig

    capture, dataset, out, dtg_cfg, ggd_cfg = sys.argv[1:6]
    out, rank, ggd_cfg = Path(out), int(os.environ["RANK"]), json.loads(ggd_cfg)
    writes, models, losses = [], [], []

    def recording(fn):
        def wrapper(path, *args, **kwargs):
            writes.append(str(path))
            return fn(path, *args, **kwargs)
        return wrapper

    for module in (dtg_train, ggd_train, ggd_model):
        for name in ("atomic_path", "write_json", "write_text", "write_bytes"):
            if hasattr(module, name):
                setattr(module, name, recording(getattr(module, name)))
    wrap, step_loss = ggd_train.wrap_ddp, ggd_train.step_loss
    ggd_train.wrap_ddp = dtg_train.wrap_ddp = lambda model, info: models.append(model) or wrap(model, info)

    def recording_loss(*args, **kwargs):
        result = step_loss(*args, **kwargs)
        losses.append(float(result.loss))
        return result

    ggd_train.step_loss = recording_loss
    dtg_train.train_dtg([capture], out / "dtg", dtg_train.DTGConfig(**json.loads(dtg_cfg)), until=4)
    source = GGDSource.open(dataset, textures=Path(capture) / "gt" / "textures", body_source="gt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ggd_train.train_ggd([source], GGDConfig(**ggd_cfg["model"]), ggd_train.TrainConfig(**ggd_cfg["train"]),
                            progress=False)
    checksums = [float(sum(p.double().sum() for p in m.parameters())) for m in models]
    (out / f"rank{rank}.json").write_text(json.dumps({"writes": writes, "checksums": checksums,
                                                      "ggd_losses": losses}))
    dist.destroy_process_group()
""")


def _ggd_train_config(runs_dir: Path, steps: int) -> dict:
    return dict(name="ggd", runs_dir=str(runs_dir), steps=steps, lr=3e-3, views=2, val_cameras=1,
                image_scale=0.5, log_every=1, checkpoint_every=100, val_every=100, val_images=1,
                val_frame_step=3)


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory, synth_test_capture, synth_test_dataset):
    """One `torchrun --nproc-per-node 2` job: DTG (batch 1 per rank, stopped at step 4 of
    6) then GGD (3 steps); returns its output folder."""
    out = tmp_path_factory.mktemp("ddp")
    script = out / "worker.py"
    script.write_text(WORKER)
    ggd = {"model": GGD_TINY, "train": _ggd_train_config(out / "runs", 3)}
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO), "PYTHONWARNINGS": "ignore"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           str(script), str(synth_test_capture), str(synth_test_dataset), str(out),
           json.dumps({**DTG_CFG, "batch": 1}), json.dumps(ggd)]
    proc = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _rank(out: Path, rank: int) -> dict:
    return json.loads((out / f"rank{rank}.json").read_text())


def test_single_process_defaults(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    info = init_distributed("cpu")
    assert info == DistInfo() and info.is_main and not info.distributed
    model = torch.nn.Linear(2, 2)
    assert wrap_ddp(model, info) is model and unwrap(model) is model
    x = torch.arange(6.0)
    assert all_reduce_mean(x) is x and shard(x, info) is x and all_gather(3) == [3]
    assert any_rank(True) and not any_rank(False)
    two = DistInfo(rank=1, world_size=2)
    assert rank_slice(6, two) == slice(3, 6) and shard(x, two).tolist() == [3.0, 4.0, 5.0]
    with pytest.raises(ValueError, match="5 items"):
        rank_slice(5, two)
    assert rank_seed(7, 0) == 7
    seeds = {rank_seed(7, 1), rank_seed(7, 2), rank_seed(7, 1, 100), rank_seed(8, 1)}
    assert len(seeds) == 4 and rank_seed(7, 1) == rank_seed(7, 1) and all(0 <= s < 2**63 for s in seeds)


def test_dtg_two_ranks_equal_one_process_and_resume_there(two_ranks, synth_test_capture, anny_body, tmp_path):
    from avatardyn_models.dtg.train import DTGConfig, train_dtg

    one = train_dtg([synth_test_capture], tmp_path / "one", DTGConfig(batch=2, **DTG_CFG), body=anny_body)
    run = two_ranks / "dtg"
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [x["step"] for x in lines] == [1, 2, 3, 4]  # one writer, no duplicated lines
    two = [x["loss"] for x in lines]
    assert two[0] == pytest.approx(one.losses[0], rel=FIRST_STEP_RTOL)  # the same two samples
    np.testing.assert_allclose(two, one.losses[:4], rtol=DTG_LOSS_RTOL)
    ranks = [_rank(two_ranks, r) for r in (0, 1)]
    assert ranks[0]["checksums"][0] == ranks[1]["checksums"][0]  # DDP kept the replicas identical

    resumed = train_dtg([synth_test_capture], run, DTGConfig(batch=2, **DTG_CFG), body=anny_body)
    assert resumed.step == 6 and len(resumed.losses) == 2
    np.testing.assert_allclose(resumed.losses, one.losses[4:], rtol=DTG_LOSS_RTOL)

    dtg_files = [[w for w in r["writes"] if w.startswith(str(run))] for r in ranks]
    assert str(run / "checkpoint.pt") in dtg_files[0] and str(run / "config.json") in dtg_files[0]
    assert dtg_files[1] == []


def test_ggd_two_ranks_sync_and_resume_in_one_process(two_ranks, synth_test_capture, synth_test_dataset):
    from avatardyn_models.ggd.data import GGDSource
    from avatardyn_models.ggd.model import GGDConfig
    from avatardyn_models.ggd.train import TrainConfig, train_ggd

    ranks = [_rank(two_ranks, r) for r in (0, 1)]
    assert ranks[1]["writes"] == [] and ranks[0]["writes"]
    assert ranks[0]["checksums"][1] == ranks[1]["checksums"][1]  # DDP kept the replicas identical
    run = two_ranks / "runs" / "ggd"
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in records if r["kind"] == "train"]
    assert [r["step"] for r in train] == [1, 2, 3]
    local = [r["ggd_losses"] for r in ranks]
    assert local[0][0] != local[1][0]  # each rank trained on its own frame
    for step, record in enumerate(train):  # the logged loss is the mean over ranks
        assert record["loss"] == pytest.approx((local[0][step] + local[1][step]) / 2, rel=1e-6)
    rng = load_file(str(run / "checkpoints" / "00000003" / "rng.safetensors"))
    assert {"generator", "generator.1", "torch"} == set(rng)

    source = GGDSource.open(synth_test_dataset, textures=synth_test_capture / "gt" / "textures", body_source="gt")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        result = train_ggd([source], GGDConfig(**GGD_TINY), TrainConfig(**_ggd_train_config(two_ranks / "runs", 4)),
                           resume=True, progress=False)
    assert result.resumed_from == 3 and result.step == 4 and np.isfinite(result.last_loss)
    records = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records if r["kind"] == "train"] == [1, 2, 3, 4]
