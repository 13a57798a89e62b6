"""The runner records a method that raises (or returns garbage) as a failure and carries on."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fflogo_core.bench.data import list_pairs
from fflogo_core.bench.methods import Method, MethodOutput, resolve
from fflogo_core.bench.runner import RunConfig, run_benchmark, run_method


def _pair_dir(root: Path, name: str, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    d = root / name
    d.mkdir(parents=True)
    pts = rng.uniform(-1, 1, (200, 3))
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, 0.0]
    np.save(d / "source.npy", pts)
    np.save(d / "target.npy", pts + T[:3, 3])
    np.save(d / "T_gt.npy", T)
    return d


def _gt(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> MethodOutput:
    T = np.eye(4)
    T[:3, 3] = (target - source).mean(0)
    return MethodOutput(T, {"stage": 0.01})


def _boom(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> MethodOutput:
    raise RuntimeError("boom")


def _nan(source: np.ndarray, target: np.ndarray, seed: int, voxel: float) -> MethodOutput:
    return MethodOutput(np.full((4, 4), np.nan))


def test_runner_survives_raising_method(tmp_path: Path) -> None:
    refs = list_pairs(_pair_dir(tmp_path, "demo", 0), "real-npy")
    methods = [Method("boom", "Boom", True, _boom), Method("gt", "GT", True, _gt), Method("nan", "NaN", False, _nan)]
    rows = run_benchmark(refs, methods, RunConfig(runs=2, progress=False), tmp_path / "out" / "results.csv")
    by = {(r.method, r.run): r for r in rows}
    assert len(rows) == 5  # boom x2, gt x2, nan x1 (deterministic)
    assert not by[("boom", 0)].ok and "RuntimeError: boom" in by[("boom", 0)].error
    assert by[("gt", 0)].ok and by[("gt", 1)].recalled and by[("gt", 0)].seed != by[("gt", 1)].seed
    assert not by[("nan", 0)].ok and "non-finite" in by[("nan", 0)].error
    with (tmp_path / "out" / "results.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 5


def test_runner_records_unreadable_pair_and_resumes(tmp_path: Path) -> None:
    d = _pair_dir(tmp_path, "demo", 1)
    refs = list_pairs(d, "real-npy")
    (d / "source.npy").write_text("not a numpy file")
    methods = [Method("gt", "GT", False, _gt)]
    out = tmp_path / "results.csv"
    rows = run_benchmark(refs, methods, RunConfig(progress=False), out)
    assert len(rows) == 1 and not rows[0].ok and rows[0].error.startswith("load:")
    again = run_benchmark(refs, methods, RunConfig(progress=False), out, resume=True)
    assert again == []  # every (pair, method, run) is already in the CSV


def test_resolve_groups_and_unknown() -> None:
    names = [m.name for m in resolve(["default"])]
    assert names[0] == "icp" and "fflogo-fpfh" in names and "cpd" not in names
    assert all(m.group == "ours" for m in resolve(["ours"]))
    with pytest.raises(ValueError, match="unknown method"):
        resolve(["nope"])


def test_logo_ablation_methods_switch_off_one_choice_each() -> None:
    """The optional LOGO ablation runs register() with logo_select / logo_polish off; default FF+LOGO has both on."""
    methods = {m.name: m for m in resolve(["fflogo-fpfh", "fflogo-fpfh-paperlogo", "fflogo-fpfh-noselect",
                                           "fflogo-fpfh-nopolish"])}
    assert dict(methods["fflogo-fpfh"].run.overrides) == {}
    assert dict(methods["fflogo-fpfh-paperlogo"].run.overrides) == {"logo_select": False, "logo_polish": False}
    assert dict(methods["fflogo-fpfh-noselect"].run.overrides) == {"logo_select": False}
    assert dict(methods["fflogo-fpfh-nopolish"].run.overrides) == {"logo_polish": False}
    assert not any(m.name.startswith("fflogo-fpfh-") for m in resolve(["default"]))


def test_method_timeout_overrides_the_global_one(tmp_path: Path) -> None:
    """A per-method timeout cuts a slow method while the others keep the (longer) global limit."""
    import time as _time

    from fflogo_core.bench.cli import _method_timeouts

    def slow(source, target, seed, voxel):
        t0 = _time.perf_counter()
        while _time.perf_counter() - t0 < 3.0:  # Python loop, so the alarm can interrupt it
            pass
        return MethodOutput(np.eye(4))

    assert _method_timeouts(["gmmreg=15", " slow = 0.5"]) == {"gmmreg": 15.0, "slow": 0.5}
    for bad in ("gmmreg", "=3", "gmmreg=x", "gmmreg=-1"):
        with pytest.raises(ValueError, match="NAME=SECONDS"):
            _method_timeouts([bad])
    cfg = RunConfig(timeout_s=10.0, method_timeouts={"slow": 0.5}, progress=False)
    ok, dt, *_ = run_method(Method("slow", "slow", False, slow), np.zeros((5, 3)), np.zeros((5, 3)), np.eye(4), 0, cfg)
    assert not ok and dt < 2.0


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl death signal is Linux-only")
def test_pool_workers_die_with_the_bench_process() -> None:
    """The pool initializer sets PR_SET_PDEATHSIG, so killing `fflogo bench` cannot leave workers running."""
    code = (
        "import ctypes, signal; from fflogo_core.bench.runner import die_with_parent\n"
        "assert die_with_parent()\n"
        "v = ctypes.c_int(); ctypes.CDLL(None).prctl(2, ctypes.byref(v), 0, 0, 0)\n"  # PR_GET_PDEATHSIG
        "print(v.value == signal.SIGTERM)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_variants_become_ours_rows_with_their_overrides() -> None:
    """`--variant NAME:field=value,...` adds 'v-NAME' running register() with those fields; a typo is an error."""
    from fflogo_core.bench.methods import variant_methods

    (m,) = variant_methods(("c1000:num_correspondences=1000,refine=none,hypothesis_score=fitness",))
    assert m.name == "v-c1000" and m.group == "ours" and m.label.startswith("FF (auto")
    assert m.run.refine == "none" and dict(m.run.overrides) == {"num_correspondences": 1000,
                                                                "hypothesis_score": "fitness"}
    (p,) = variant_methods(("p:logo_polish=False,logo_select=true",))  # Python's and JSON's booleans
    assert dict(p.run.overrides) == {"logo_polish": False, "logo_select": True}
    (t,) = variant_methods(("ms:fpfh_extra_radius_factors=[3.0,8.0],refine=none",))  # a list keeps its commas
    assert t.run.refine == "none" and dict(t.run.overrides) == {"fpfh_extra_radius_factors": [3.0, 8.0]}
    assert [x.name for x in resolve(["icp"], None, ("a:refine=go",))] == ["icp", "v-a"]
    with pytest.raises(ValueError, match="num_corespondences"):
        variant_methods(("typo:num_corespondences=5",))
    with pytest.raises(ValueError, match="--variant"):
        variant_methods(("bad:novalue",))
