"""ONNX / TorchScript export: parity, dtypes, dynamic batch, normaliser inside the graph, errors."""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from reciperl.io.checkpoint import CheckpointError
from reciperl.io.export import ExportError, export_onnx, export_run, export_torchscript, parity_observations
from reciperl.learn.runner import Trainer
from reciperl.nn.actor_critic import DeterministicPolicy
from reciperl.recipe import load_recipe

ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")

SMALL = {"train.total_steps": 256, "rollout.num_envs": 2, "rollout.steps_per_env": 64, "code_level.obs_norm": True}


def _train(env_id: str, run_dir=None) -> Trainer:
    t = Trainer(load_recipe("ppo", dict(SMALL)), env_id, run_dir=run_dir)
    t.learn()
    return t


@pytest.fixture(scope="module")
def cartpole() -> Trainer:
    return _train("CartPole-v1")


@pytest.fixture(scope="module")
def pendulum() -> Trainer:
    return _train("Pendulum-v1")


def _eager(model, obs: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return DeterministicPolicy(model).eval()(obs)


def _onnx_run(path, obs: torch.Tensor) -> np.ndarray:
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return sess.run(["action"], {"obs": obs.numpy()})[0]


@pytest.mark.parametrize("which", ["cartpole", "pendulum"])
def test_onnx_parity_dtypes_and_dynamic_batch(which, request, tmp_path):
    t = request.getfixturevalue(which)
    model = t.model
    assert model.obs_norm is not None and float(model.obs_norm.count) > 0
    discrete = which == "cartpole"
    rep = export_onnx(model, tmp_path / "sub" / "p.onnx")
    assert rep["format"] == "onnx" and rep["samples"] == 256 and rep["path"] == str(tmp_path / "sub" / "p.onnx")
    if discrete:
        assert rep["action_agreement"] >= 0.99
    else:
        assert rep["max_abs_diff"] <= 1e-4
    m = onnx.load(rep["path"])
    onnx.checker.check_model(m)
    sess = ort.InferenceSession(rep["path"], providers=["CPUExecutionProvider"])
    (inp,), (out,) = sess.get_inputs(), sess.get_outputs()
    assert (inp.name, inp.type) == ("obs", "tensor(float)")
    assert inp.shape[1] == model.obs_dim and not isinstance(inp.shape[0], int)  # symbolic batch axis
    assert out.name == "action"
    assert out.type == ("tensor(int64)" if discrete else "tensor(float)")
    for n in (1, 7):
        obs = parity_observations(model, n=n, seed=5)
        got = _onnx_run(rep["path"], obs)
        want = _eager(model, obs).numpy()
        assert got.shape == want.shape == ((n,) if discrete else (n, 1))
        if discrete:
            np.testing.assert_array_equal(got, want)
        else:
            np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)


@pytest.mark.parametrize("which", ["cartpole", "pendulum"])
def test_torchscript_parity(which, request, tmp_path):
    t = request.getfixturevalue(which)
    rep = export_torchscript(t.model, tmp_path / "p.pt")
    assert rep["format"] == "torchscript" and rep["samples"] == 256
    key = "action_agreement" if which == "cartpole" else "max_abs_diff"
    assert key in rep
    loaded = torch.jit.load(rep["path"])
    obs = parity_observations(t.model, n=3, seed=9)
    got = loaded(obs)
    want = _eager(t.model, obs)
    assert got.dtype == want.dtype and got.shape == want.shape
    torch.testing.assert_close(got, want, atol=1e-6, rtol=0)


@pytest.mark.parametrize("which", ["cartpole", "pendulum"])
def test_normaliser_is_inside_the_exported_graph(which, request, tmp_path):
    t = request.getfixturevalue(which)
    model = t.model
    onnx_rep = export_onnx(model, tmp_path / "p.onnx")
    ts_rep = export_torchscript(model, tmp_path / "p.pt")
    obs = parity_observations(model, n=256, seed=3)
    before = _eager(model, obs)
    saved = {k: v.clone() for k, v in model.obs_norm.state_dict().items()}
    try:
        std = model.obs_norm.var.sqrt()
        model.obs_norm.mean.add_(3.0 * std)
        model.obs_norm.var.mul_(9.0)
        after = _eager(model, obs)
        if which == "cartpole":
            assert (after != before).any()
        else:
            assert (after - before).abs().max() > 1e-3
        onnx_out = torch.from_numpy(_onnx_run(onnx_rep["path"], obs))
        ts_out = torch.jit.load(ts_rep["path"])(obs)
        for out in (onnx_out, ts_out):
            torch.testing.assert_close(out, before, atol=1e-5, rtol=0)
    finally:
        model.obs_norm.load_state_dict(saved)


def test_export_leaves_model_untouched(cartpole, tmp_path):
    model = cartpole.model
    model.train()
    sd = {k: v.clone() for k, v in model.state_dict().items()}
    export_onnx(model, tmp_path / "p.onnx")
    export_torchscript(model, tmp_path / "p.pt")
    assert model.training
    for k, v in model.state_dict().items():
        assert torch.equal(v, sd[k]) and v.dtype == sd[k].dtype


def test_export_run_writes_files(tmp_path):
    run = tmp_path / "run"
    _train("CartPole-v1", run_dir=run)
    reps = export_run(run, onnx=True, torchscript=True)
    assert [r["format"] for r in reps] == ["onnx", "torchscript"]
    assert (run / "policy.onnx").is_file() and (run / "policy.pt").is_file()
    meta = {p.key: p.value for p in onnx.load(str(run / "policy.onnx")).metadata_props}
    assert (meta["action_space"], meta["action_n"], meta["action_clipped"], meta["observation_shape"]) == ("discrete", "2", "false", "[4]")
    out = tmp_path / "out"
    reps = export_run(run, onnx=False, torchscript=True, out_dir=out)
    assert len(reps) == 1 and (out / "policy.pt").is_file() and not (out / "policy.onnx").exists()
    with pytest.raises(ValueError):
        export_run(run, onnx=False, torchscript=False)


def test_export_run_missing_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        export_run(tmp_path / "no_such_run", onnx=False, torchscript=True)
    (tmp_path / "empty_run" / "checkpoints").mkdir(parents=True)
    with pytest.raises(CheckpointError, match="last.pt"):
        export_run(tmp_path / "empty_run", onnx=True, torchscript=False)


def test_missing_onnxruntime_is_an_export_error(cartpole, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # makes `import onnxruntime` raise ImportError
    with pytest.raises(ExportError, match=r"reciperl\[export\]"):
        export_onnx(cartpole.model, tmp_path / "p.onnx")
    assert not (tmp_path / "p.onnx").exists()


@pytest.mark.parametrize("which", ["cartpole", "pendulum"])
def test_parity_failure_raises_and_writes_nothing(which, request, tmp_path, monkeypatch):
    import importlib

    mod = importlib.import_module("reciperl.io.export")
    monkeypatch.setattr(mod, "CONTINUOUS_TOL", -1.0)  # no difference is small enough
    monkeypatch.setattr(mod, "DISCRETE_AGREEMENT", 1.01)  # no agreement is high enough
    model = request.getfixturevalue(which).model
    for fn, name in ((export_onnx, "p.onnx"), (export_torchscript, "p.pt")):
        with pytest.raises(ExportError, match="not written"):
            fn(model, tmp_path / name)
        assert not (tmp_path / name).exists()
    assert os.listdir(tmp_path) == []  # no temporary file either


def test_directory_path_is_refused(cartpole, tmp_path):
    with pytest.raises(ExportError, match="directory"):
        export_torchscript(cartpole.model, tmp_path)


def test_export_failures_are_one_cli_error_line(tmp_path, monkeypatch, capsys):
    from reciperl.cli import main

    run = tmp_path / "run"
    _train("CartPole-v1", run_dir=run)
    # the exporter itself fails
    monkeypatch.setattr(torch.jit, "trace", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("tracer broke")))
    assert main(["export", str(run), "--torchscript"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: TorchScript export to") and "tracer broke" in err[0]
    monkeypatch.undo()
    # the output folder cannot be made (a path under a file)
    (tmp_path / "afile").write_text("x")
    assert main(["export", str(run), "--torchscript", "--out", str(tmp_path / "afile" / "sub")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ")


def test_a_full_disk_keeps_the_previous_export_and_is_one_error_line(tmp_path, monkeypatch, capsys):
    """ENOSPC while writing policy.onnx / policy.pt: the earlier export stays byte for byte, no temp file, one line."""
    import reciperl.io.checkpoint as ckmod
    from reciperl.cli import main

    run = tmp_path / "run"
    _train("CartPole-v1", run_dir=run)
    assert main(["export", str(run), "--onnx", "--torchscript"]) == 0
    capsys.readouterr()
    before = {n: (run / n).read_bytes() for n in ("policy.onnx", "policy.pt")}
    listing = sorted(os.listdir(run))

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(ckmod.os, "fsync", full)
    for flag, name in (("--onnx", "policy.onnx"), ("--torchscript", "policy.pt")):
        assert main(["export", str(run), flag]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and name in err[0] and "disk is full: free space and export again" in err[0], err
    monkeypatch.undo()
    assert sorted(os.listdir(run)) == listing  # no temporary file left behind
    assert {n: (run / n).read_bytes() for n in before} == before
    torch.jit.load(str(run / "policy.pt"))  # still a whole, loadable file
    onnx.checker.check_model(onnx.load(str(run / "policy.onnx")))


@pytest.mark.slow  # a subprocess or several runs: make test-slow
def test_a_file_size_limit_keeps_the_previous_export(tmp_path):
    """A real short write: RLIMIT_FSIZE in a child makes the write fail with EFBIG; the old policy.pt survives."""
    resource = pytest.importorskip("resource")
    run = tmp_path / "run"
    _train("CartPole-v1", run_dir=run)
    old = b"previous export" * 10
    (run / "policy.pt").write_bytes(old)
    code = ("import resource, sys; from reciperl.cli import main; "
            "resource.setrlimit(resource.RLIMIT_FSIZE, (4096, resource.RLIM_INFINITY)); "
            f"sys.exit(main(['export', {str(run)!r}, '--torchscript']))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (os.environ.get("PYTHONPATH"), str(__import__("pathlib").Path(__file__).parents[2])) if p)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 2, out.stderr
    err = out.stderr.strip().splitlines()
    assert err and err[-1].startswith("error: ") and "policy.pt" in err[-1] and "file-size limit" in err[-1], out.stderr
    assert (run / "policy.pt").read_bytes() == old
    assert not [n for n in os.listdir(run) if n.endswith(".tmp")]


def test_exports_carry_metadata_and_clip_box_actions_to_the_bounds(tmp_path):
    """Pendulum's torque is bounded to [-2, 2]: the exported policy outputs the Python policy's deterministic
    action clipped to those bounds (what the env boundary does in training), in and out of bounds."""
    import json

    import reciperl
    from reciperl.io.export import policy_metadata

    run = tmp_path / "run"
    _train("Pendulum-v1", run_dir=run)
    export_run(run)
    policy = reciperl.load(run)
    meta = {p.key: p.value for p in onnx.load(str(run / "policy.onnx")).metadata_props}
    assert meta == policy_metadata(policy)
    assert (meta["reciperl_version"], meta["recipe"], meta["env_id"]) == (reciperl.__version__, "ppo", "Pendulum-v1")
    assert (meta["action_space"], meta["action_clipped"], meta["input"], meta["output"]) == ("box", "true", "obs", "action")
    assert json.loads(meta["observation_shape"]) == [3] and json.loads(meta["observation_layout"]) == {}
    assert (json.loads(meta["action_shape"]), json.loads(meta["action_low"]), json.loads(meta["action_high"])) == ([1], [-2.0], [2.0])
    sess = ort.InferenceSession(str(run / "policy.onnx"), providers=["CPUExecutionProvider"])
    assert sess.get_modelmeta().custom_metadata_map == meta
    extra = {"metadata.json": ""}
    torch.jit.load(str(run / "policy.pt"), _extra_files=extra)
    assert json.loads(extra["metadata.json"]) == meta
    # move the policy's mean so that the median action sits on the upper bound: half the actions leave it
    obs = parity_observations(policy.model, n=64, seed=4)
    raw0 = policy.predict(obs.numpy(), deterministic=True)[0]
    with torch.no_grad():
        policy.model.actor_head.bias += float(2.0 - np.median(raw0))
    raw = policy.predict(obs.numpy(), deterministic=True)[0]
    assert (raw > 2.0 + 1e-3).sum() >= 16 and (raw < 2.0 - 1e-3).sum() >= 16
    onnx_rep = export_onnx(policy.model, tmp_path / "moved.onnx", action_space=policy.action_space, metadata=meta)
    ts_rep = export_torchscript(policy.model, tmp_path / "moved.pt", action_space=policy.action_space)
    want = np.clip(raw, -2.0, 2.0)
    np.testing.assert_allclose(_onnx_run(onnx_rep["path"], obs), want, atol=1e-5, rtol=0)
    np.testing.assert_allclose(torch.jit.load(ts_rep["path"])(obs).numpy(), want, atol=1e-5, rtol=0)
    # without the action space the file keeps the unclipped mean (the Python policy's own output)
    np.testing.assert_allclose(_onnx_run(export_onnx(policy.model, tmp_path / "raw.onnx")["path"], obs), raw, atol=1e-5, rtol=0)
