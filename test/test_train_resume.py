"""Training resumes step-exactly: 2 steps then 2 resumed steps equal 4 in one go (weights, optimiser, log.csv)."""
from __future__ import annotations

import argparse
import random
import shutil
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from fflogo_core.nn import cli
from fflogo_core.nn import train as train_mod
from fflogo_core.nn.config import LossConfig, ModelConfig, PrepareConfig
from fflogo_core.nn.data import build_cache
from fflogo_core.nn.resume import preserved_rng, read_log, rng_state, set_rng_state, start_log, write_row
from fflogo_core.nn.synthetic import SyntheticConfig, synthetic_pair
from fflogo_core.nn.train import TrainConfig, train
from fflogo_core.nn.weights import load_model, read_checkpoint

PREP = PrepareConfig(voxel_size=0.1, max_superpoints=64)
MODEL = ModelConfig(local_dim=16, hidden=16, out_dim=16, embed_dim=8, heads=2, blocks=1)
LOSS = LossConfig(fine_anchors=64)  # fewer anchors than points: the loop generator's draw matters
SEEDS = [11, 12, 13]  # 3 pairs per epoch: step 2 lies inside epoch 0, step 4 inside epoch 1


@pytest.fixture(scope="module")
def pairs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Three tiny cached synthetic pairs."""
    small = SyntheticConfig(density=150.0, room=(4.0, 5.0))
    paths = build_cache(tmp_path_factory.mktemp("cache"), SEEDS, lambda s: synthetic_pair(s, small), PREP, LOSS,
                        progress=False)
    assert len(paths) == len(SEEDS)
    return paths


def run(pairs: list[Path], out: Path, steps: int | None, **kw: Any) -> dict[str, float]:
    """Train the tiny model in out for at most `steps` steps (validating on the first pair)."""
    cfg = TrainConfig(out_dir=str(out), epochs=5, lr=2e-3, threads=1, val_ransac=False, max_steps=steps,
                      model=MODEL, prepare=PREP, loss=LOSS, **kw)
    return train(cfg, pairs, pairs[:1], progress=False)


@pytest.fixture(scope="module")
def runs(pairs: list[Path], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Run folders: 4 steps in one go ("once"); 2 steps ("half", kept) then 2 resumed steps ("split")."""
    root = tmp_path_factory.mktemp("runs")
    run(pairs, root / "once", 4)
    run(pairs, root / "split", 2, checkpoint_every=1)
    shutil.copytree(root / "split", root / "half")
    run(pairs, root / "split", 2, checkpoint_every=1)
    return {k: root / k for k in ("once", "half", "split")}


def assert_equal(a: Any, b: Any, where: str = "") -> None:
    """Bit-identical nested checkpoint entries (tensors by torch.equal)."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            assert_equal(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def exact_state(run_dir: Path) -> dict[str, Any]:
    """last.pt's weights, optimiser, scheduler and loop state, less what legitimately differs between runs.

    wall_s is time; best may differ because a stopped run also validated its partial epoch.
    """
    ckpt = read_checkpoint(run_dir / "last.pt")
    loop = {k: v for k, v in ckpt["train_state"].items() if k not in ("wall_s", "best")}
    return {"state_dict": ckpt["state_dict"], "optimizer": ckpt["optimizer"], "scheduler": ckpt["scheduler"],
            "train_state": loop}


def log_rows(run_dir: Path) -> list[dict[str, str]]:
    """log.csv rows without the wall time."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read_log(run_dir / "log.csv")]


def resume_broken(runs: dict[str, Path], tmp_path: Path, pairs: list[Path], key: str, value: Any) -> dict[str, Any]:
    """The state after resuming the 2-step run for 2 steps with train_state[key] replaced by value."""
    out = tmp_path / "broken"
    shutil.copytree(runs["half"], out)
    ckpt = torch.load(out / "last.pt", weights_only=True)
    ckpt["train_state"][key] = value
    torch.save(ckpt, out / "last.pt")
    run(pairs, out, 2)
    return exact_state(out)


def test_stopped_and_resumed_run_is_bit_identical_to_one_run(runs):
    half = read_checkpoint(runs["half"] / "last.pt")["train_state"]
    assert (half["epoch"], half["pos"], half["global_step"]) == (0, 2, 2)  # the stop fell mid-epoch
    once = exact_state(runs["once"])
    assert (once["train_state"]["epoch"], once["train_state"]["pos"]) == (1, 1)  # 4 steps crossed an epoch end
    assert_equal(once, exact_state(runs["split"]))


@pytest.mark.parametrize("key", ["pos", "generator"])
def test_resume_check_sees_a_lost_data_position_or_generator(runs, tmp_path, pairs, key):
    """The comparison is sensitive: resuming at the epoch's start, or with a fresh generator, gives other weights."""
    value = 0 if key == "pos" else torch.Generator().manual_seed(0).get_state()
    broken = resume_broken(runs, tmp_path, pairs, key, value)
    with pytest.raises(AssertionError):
        assert_equal(exact_state(runs["once"])["state_dict"], broken["state_dict"])


def test_log_covers_the_history_once_per_epoch(runs):
    assert [(r["epoch"], r["iters"], r["global_step"]) for r in log_rows(runs["half"])] == [("0", "2", "2")]
    rows = log_rows(runs["once"])
    assert [(r["epoch"], r["iters"], r["global_step"]) for r in rows] == [("0", "3", "3"), ("1", "1", "4")]
    assert log_rows(runs["split"]) == rows  # the partial row of epoch 0 was superseded, values equal
    assert (runs["split"] / "curves.png").stat().st_size > 0


def test_killed_run_resumes_from_its_periodic_checkpoint(runs, tmp_path, pairs, monkeypatch):
    """A run dying in step 3 resumes from the step-2 checkpoint (checkpoint_every=2) and catches up exactly."""
    real, calls = train_mod.train_step, []

    def dying(*args: Any) -> tuple[float, float, float]:
        """train_step that fails on its third call."""
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("killed")
        return real(*args)

    monkeypatch.setattr(train_mod, "train_step", dying)
    with pytest.raises(RuntimeError, match="killed"):
        run(pairs, tmp_path / "run", None, checkpoint_every=2)
    monkeypatch.undo()
    assert log_rows(tmp_path / "run") == []  # no epoch ended or stopped: no row yet
    run(pairs, tmp_path / "run", 2)
    assert_equal(exact_state(runs["once"]), exact_state(tmp_path / "run"))
    assert log_rows(tmp_path / "run") == log_rows(runs["once"])


def test_hours_budget_stops_after_the_current_step(tmp_path, pairs):
    run(pairs, tmp_path / "run", None, hours=1e-9)
    assert read_checkpoint(tmp_path / "run" / "last.pt")["train_state"]["global_step"] == 1
    assert [r["iters"] for r in log_rows(tmp_path / "run")] == ["1"]


def test_best_is_weights_only_and_small(runs):
    ckpt = read_checkpoint(runs["split"] / "best.pt")
    assert not {"optimizer", "scheduler", "train_state"} & ckpt.keys()
    assert (runs["split"] / "best.pt").stat().st_size < 20e6
    assert isinstance(load_model(runs["split"] / "best.pt"), torch.nn.Module)


def test_log_rule_supersedes_the_epoch_and_drops_rows_past_the_checkpoint(tmp_path):
    log = tmp_path / "log.csv"
    start_log(log, None)
    for epoch, step in ((0, 2), (0, 3), (1, 4), (2, 6)):
        write_row(log, {"epoch": epoch, "iters": 1, "global_step": step, "train_loss": 1.0})
    assert [(r["epoch"], r["global_step"]) for r in read_log(log)] == [("0", "3"), ("1", "4"), ("2", "6")]
    start_log(log, 5)  # last.pt is at step 5: the row of step 6 came from a run that died after it
    assert [r["global_step"] for r in read_log(log)] == ["3", "4"]
    write_row(log, {"epoch": 0, "iters": 3, "global_step": 3})  # a rewritten epoch supersedes the later ones
    assert [r["epoch"] for r in read_log(log)] == ["0"]


def test_resume_flags(tmp_path, pairs):
    p = argparse.ArgumentParser()
    cli.add_arguments(p)
    modes = [cli.resume_mode(p.parse_args(a)) for a in ([], ["--resume"], ["--no-resume"])]
    assert modes == ["auto", "require", "never"]
    for bad in (["--resume", "--no-resume"], ["--max-minutes", "5"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)
    assert p.parse_args(["--hours", "0.5", "--max-steps", "7"]).max_steps == 7
    cfg = TrainConfig(out_dir=str(tmp_path / "none"), model=MODEL, prepare=PREP)
    with pytest.raises(FileNotFoundError, match="--resume"):
        train(cfg, pairs, [], resume="require", progress=False)


def draws() -> tuple[float, float, float]:
    """One draw of each global RNG (python, numpy, torch)."""
    return random.random(), float(np.random.rand()), float(torch.rand(1))


def test_global_rng_states_round_trip_through_a_checkpoint(tmp_path):
    """rng_state() survives a weights_only load and restores the draws; preserved_rng undoes a block's draws."""
    torch.save({"rng": rng_state()}, tmp_path / "rng.pt")
    first = draws()
    set_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True)["rng"])
    with preserved_rng():
        draws()
    assert draws() == first


def test_a_run_started_from_weights_begins_there_and_can_keep_its_skip_scale(runs, tmp_path, pairs):
    """--init: step 0 of a new run is the given weights (not a fresh seeded network); --fixed-skip-scale keeps s while
    the rest trains; weights of another architecture are refused."""
    start = str(runs["once"] / "best.pt")
    given = load_model(start).state_dict()
    s0 = given["skip_log_scale"]
    cfg = TrainConfig(out_dir=str(tmp_path / "zero"), threads=1, model=MODEL, prepare=PREP, loss=LOSS)
    fresh = train_mod.open_session(cfg, pairs, pairs[:1], None, "never").net.state_dict()
    began = train_mod.open_session(replace(cfg, init_weights=start), pairs, pairs[:1], None, "never").net.state_dict()
    assert_equal(began, given)
    assert any(not torch.equal(fresh[n], given[n]) for n in given)
    run(pairs, tmp_path / "fixed", 2, init_weights=start, fixed_skip_scale=True)
    fixed = load_model(tmp_path / "fixed" / "last.pt").state_dict()
    moved = [n for n in given if not torch.equal(fixed[n], given[n])]
    assert moved and "skip_log_scale" not in moved
    run(pairs, tmp_path / "free", 2, init_weights=start)
    assert not torch.equal(load_model(tmp_path / "free" / "last.pt").state_dict()["skip_log_scale"], s0)
    other = ModelConfig(local_dim=8, hidden=16, out_dim=16, embed_dim=8, heads=2, blocks=1)
    cfg = TrainConfig(out_dir=str(tmp_path / "other"), max_steps=1, threads=1, val_ransac=False, model=other,
                      prepare=PREP, loss=LOSS, init_weights=start)
    with pytest.raises(ValueError, match="differs"):
        train(cfg, pairs, pairs[:1], progress=False)
    with pytest.raises(ValueError, match="fixed-skip-scale"):  # resuming the fixed run with s trained again
        run(pairs, tmp_path / "fixed", 3, init_weights=start)
