"""Export the deterministic policy (normaliser + actor + Gaussian mean / categorical argmax).

Both formats take one ``float32`` input ``obs`` of shape ``[batch, obs_dim]`` (dynamic batch) and
return ``action``: ``float32 [batch, act_dim]`` for Box action spaces, ``int64 [batch]`` for Discrete
ones and ``int64 [batch, k]`` for MultiDiscrete (one index per component) and MultiBinary (0 / 1 per
component) ones. The observation normaliser is part of the graph (its float64 statistics are cast to float32
inside it), so the exported file consumes raw environment observations.

Every export is checked before it is written: the exporter serialises into memory, 256 observations
around the normaliser's statistics go through the eager policy and those bytes, and a mismatch
raises :class:`ExportError`. Only a checked artefact reaches the disk, through the same atomic,
fsynced path as checkpoints (:func:`reciperl.io.checkpoint.write_atomic`): a full disk, a file-size
limit or a kill mid-write leaves the previous ``policy.onnx`` / ``policy.pt`` whole and raises one
:class:`~reciperl.io.checkpoint.CheckpointError` naming the file and the cause.

Given the policy's action space (:func:`export_run` always gives it), a Box policy's actions are
clipped to the space's bounds inside the graph: the exported policy outputs what the environment
receives in reciperl's own training and evaluation, where the env boundary clips (the Python
policy, :class:`~reciperl.policies.TrainedPolicy`, returns the unclipped Gaussian mean and leaves
the clipping to that boundary). Discrete actions are indices already. Each file also says what it
is: the ONNX file in its ``metadata_props``, the TorchScript file in an extra file
``metadata.json`` (``torch.jit.load(path, _extra_files={"metadata.json": ""})``), both holding
:func:`policy_metadata`: action space and bounds, observation shape and layout, recipe, env and
reciperl version.

ONNX uses PyTorch's TorchScript-based exporter (``dynamo=False``): it needs only ``onnx`` for
checking and ``onnxruntime`` for the parity run. Should that exporter be unavailable (it is
deprecated upstream), the ``torch.export``-based one is used when ``onnxscript`` is installed.
"""

from __future__ import annotations

import copy
import inspect
import io
import json
import tempfile
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from reciperl.io.checkpoint import write_atomic
from reciperl.nn.actor_critic import ActorCritic, DeterministicPolicy

PARITY_SAMPLES = 256
CONTINUOUS_TOL = 1e-4
DISCRETE_AGREEMENT = 0.99
_INSTALL_HINT = "pip install 'reciperl[export]'"


class ExportError(RuntimeError):
    """A policy cannot be exported, or the exported file does not reproduce the eager policy."""


# ---------------------------------------------------------------------------- helpers
class BoundedPolicy(DeterministicPolicy):
    """The deterministic policy with its Box actions clipped to ``[low, high]`` (per dimension; an
    infinite bound leaves that side open), as the env boundary clips them in training and evaluation."""

    def __init__(self, model: ActorCritic, low: Tensor, high: Tensor) -> None:
        super().__init__(model)
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32).reshape(-1))
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32).reshape(-1))

    def forward(self, obs: Tensor) -> Tensor:
        return torch.maximum(torch.minimum(super().forward(obs), self.high), self.low)


def _box_bounds(action_space: Any) -> tuple[Tensor, Tensor] | None:
    """``(low, high)`` of a Box action space with some finite bound; None for Discrete, None and unbounded Boxes."""
    import gymnasium as gym
    import numpy as np

    if not isinstance(action_space, gym.spaces.Box):
        return None
    low, high = np.asarray(action_space.low, np.float64), np.asarray(action_space.high, np.float64)
    if not (np.isfinite(low).any() or np.isfinite(high).any()):
        return None
    return torch.as_tensor(low), torch.as_tensor(high)


def _cpu_policy(model: ActorCritic, action_space: Any = None) -> DeterministicPolicy:
    """A frozen CPU copy: exporting neither moves nor switches the mode of the caller's model.

    With a bounded Box ``action_space`` the copy clips its actions to the bounds (:class:`BoundedPolicy`).
    """
    if not isinstance(model, ActorCritic):
        raise TypeError(f"export needs an ActorCritic, got {type(model).__name__}")
    m = copy.deepcopy(model).cpu().eval()
    for p in m.parameters():
        p.requires_grad_(False)
    bounds = None if _discrete(m) else _box_bounds(action_space)
    if bounds is not None:
        with torch.no_grad():
            dims = int(DeterministicPolicy(m)(torch.zeros(1, m.obs_dim)).shape[-1])
        if bounds[0].numel() != dims:
            raise ExportError(f"the action space {action_space} does not fit the policy's {dims} action dimensions")
        return BoundedPolicy(m, *bounds).eval()
    return DeterministicPolicy(m).eval()


def _json_floats(x: Any) -> Any:
    return [float(v) for v in torch.as_tensor(x).reshape(-1).tolist()]


def policy_metadata(policy: Any) -> dict[str, str]:
    """What an exported file says about itself (every value a string; structured ones as JSON, with
    ``Infinity`` for an unbounded side): ``reciperl_version``, ``recipe``, ``env_id``,
    ``observation_shape``, ``observation_dtype``, ``observation_layout`` (``{group: [start, stop]}`` of
    the flat observation; ``{}`` when it has no named groups), ``action_space`` (``discrete`` /
    ``multi_discrete`` / ``multi_binary`` / ``box``), ``action_shape``, ``action_n`` (Discrete),
    ``action_nvec`` (MultiDiscrete) or ``action_low`` / ``action_high`` (Box), ``action_clipped``
    (``true`` when the file clips Box actions to those bounds), and the tensor names ``input`` / ``output``.

    ``policy``: a :class:`~reciperl.policies.TrainedPolicy` (what :func:`reciperl.load` returns).
    """
    import gymnasium as gym

    from reciperl import __version__

    obs, act = policy.observation_space, policy.action_space
    recipe = getattr(policy, "recipe", None)
    meta = {
        "reciperl_version": __version__,
        "recipe": getattr(recipe, "name", "") or "",
        "env_id": getattr(policy, "env_id", "") or "",
        "observation_shape": json.dumps([int(d) for d in obs.shape]),
        "observation_dtype": str(obs.dtype),
        "observation_layout": json.dumps({k: [int(a), int(b)] for k, (a, b) in (getattr(policy, "layout", None) or {}).items()}),
        "input": "obs",
        "output": "action",
    }
    if isinstance(act, gym.spaces.Discrete):
        meta.update(action_space="discrete", action_shape="[]", action_n=str(int(act.n)), action_clipped="false")
    elif isinstance(act, gym.spaces.MultiDiscrete):
        meta.update(action_space="multi_discrete", action_shape=json.dumps([int(d) for d in act.shape]),
                    action_nvec=json.dumps([int(n) for n in act.nvec.reshape(-1)]), action_clipped="false")
    elif isinstance(act, gym.spaces.MultiBinary):
        meta.update(action_space="multi_binary", action_shape=json.dumps([int(d) for d in act.shape]), action_clipped="false")
    else:
        meta.update(action_space="box", action_shape=json.dumps([int(d) for d in act.shape]),
                    action_low=json.dumps(_json_floats(act.low)), action_high=json.dumps(_json_floats(act.high)),
                    action_clipped=json.dumps(_box_bounds(act) is not None))
    return meta


def _discrete(model: ActorCritic) -> bool:
    return bool(getattr(model.dist, "discrete", False))


def parity_observations(model: ActorCritic, n: int = PARITY_SAMPLES, seed: int = 0) -> Tensor:
    """``n`` float32 observations spread over twice the normaliser's std around its mean.

    Without a normaliser (or before it has seen data) standard normal samples scaled by 2 are used.
    """
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(n, model.obs_dim, generator=g, dtype=torch.float64)
    norm = model.obs_norm
    if norm is not None and float(norm.count) > 0:
        mean = norm.mean.detach().cpu().to(torch.float64)
        std = norm.std().detach().cpu().to(torch.float64)
        x = mean + 2.0 * std * z
    else:
        x = 2.0 * z
    return x.to(torch.float32)


def _compare(expected: Tensor, got: Tensor, discrete: bool, path: Path, fmt: str) -> dict[str, Any]:
    report: dict[str, Any] = {"path": str(path), "format": fmt, "samples": int(expected.shape[0]), "discrete": discrete}
    if tuple(got.shape) != tuple(expected.shape):
        raise ExportError(f"{fmt} export {path}: output shape {tuple(got.shape)} != eager {tuple(expected.shape)}")
    if discrete:
        agree = float((got.to(torch.int64) == expected.to(torch.int64)).to(torch.float64).mean())
        report["action_agreement"] = agree
        if agree < DISCRETE_AGREEMENT:
            raise ExportError(
                f"{fmt} export {path} picks the eager policy's action on only {agree:.1%} of "
                f"{expected.shape[0]} test observations (need >= {DISCRETE_AGREEMENT:.0%})"
            )
    else:
        diff = float((got.to(torch.float64) - expected.to(torch.float64)).abs().max())
        report["max_abs_diff"] = diff
        if not diff <= CONTINUOUS_TOL:  # also catches NaN
            raise ExportError(
                f"{fmt} export {path} differs from the eager policy by up to {diff:.3g} "
                f"(tolerance {CONTINUOUS_TOL:g}) on {expected.shape[0]} test observations"
            )
    return report


def _checked(check: Any) -> dict[str, Any]:
    """Run ``check()`` on the serialised artefact: one that fails is never written, so it cannot be deployed by mistake."""
    try:
        return check()
    except ExportError as e:
        raise ExportError(f"{e} (the file was not written; an earlier export there is unchanged)") from None


def _prepare_path(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise ExportError(f"{path} is a directory; pass a file path for the exported policy")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


# ---------------------------------------------------------------------------- ONNX
def _require_onnx() -> tuple[Any, Any]:
    try:
        import onnx
        import onnxruntime
    except ImportError as e:
        raise ExportError(f"ONNX export needs onnx and onnxruntime ({e.name or e} is missing): {_INSTALL_HINT}") from None
    return onnx, onnxruntime


def _torch_onnx_export(policy: DeterministicPolicy, dummy: Tensor, path: Path, opset: int) -> tuple[bytes, str]:
    """Serialise ``policy`` as ONNX in memory; returns the bytes and the exporter used ("torchscript" or "dynamo").

    ``path`` only names the target in messages: nothing is written here.
    """
    common = dict(input_names=["obs"], output_names=["action"], opset_version=opset)
    axes = {"obs": {0: "batch"}, "action": {0: "batch"}}
    has_dynamo_flag = "dynamo" in inspect.signature(torch.onnx.export).parameters
    errors: list[str] = []
    # 1. the TorchScript-based exporter: no extra dependency, handles this small graph exactly
    try:
        with warnings.catch_warnings():
            # "legacy exporter" deprecation notices are not actionable for the user here
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            warnings.filterwarnings("ignore", message=".*legacy TorchScript-based ONNX export.*")
            kw: dict[str, Any] = dict(common, dynamic_axes=axes, do_constant_folding=True)
            if has_dynamo_flag:
                kw["dynamo"] = False
            buf = io.BytesIO()
            torch.onnx.export(policy, (dummy,), buf, **kw)
        return buf.getvalue(), "torchscript"
    except Exception as e:  # noqa: BLE001 - try the other exporter, report both on failure
        errors.append(f"TorchScript-based exporter: {type(e).__name__}: {e}")
    # 2. the torch.export-based exporter (needs onnxscript)
    if has_dynamo_flag:
        try:
            import onnxscript  # noqa: F401
        except ImportError:
            errors.append("torch.export-based exporter: needs `pip install onnxscript`")
        else:
            try:
                batch = torch.export.Dim("batch", min=1)
                prog = torch.onnx.export(
                    policy, (dummy,), dynamo=True, dynamic_shapes=({0: batch},), external_data=False, **common
                )
                with tempfile.TemporaryDirectory() as d:  # it saves to a path only: read it back into memory
                    prog.save(str(Path(d) / path.name))
                    return (Path(d) / path.name).read_bytes(), "dynamo"
            except Exception as e:  # noqa: BLE001
                errors.append(f"torch.export-based exporter: {type(e).__name__}: {e}")
    raise ExportError("ONNX export failed with every available exporter:\n  " + "\n  ".join(errors))


def export_onnx(model: ActorCritic, path: str | Path, opset: int = 17, action_space: Any = None,
                metadata: dict[str, str] | None = None) -> dict[str, Any]:
    """Write the deterministic policy as ONNX (input ``obs`` float32 [batch, obs_dim], output ``action``).

    ``action_space``: a bounded Box clips the actions to its bounds in the graph (see the module notes).
    ``metadata``: strings stored in the model's ``metadata_props`` (``onnx.load(p).metadata_props``,
    ``onnxruntime``'s ``session.get_modelmeta().custom_metadata_map``); :func:`export_run` stores
    :func:`policy_metadata`. Returns the parity report ``{"path", "format": "onnx", "samples",
    "max_abs_diff" | "action_agreement", ...}``.
    """
    onnx, ort = _require_onnx()
    path = _prepare_path(path)
    policy = _cpu_policy(model, action_space)
    discrete = _discrete(policy.model)
    dummy = parity_observations(policy.model, n=2, seed=1)
    with torch.no_grad():
        data, exporter = _torch_onnx_export(policy, dummy, path, opset)
    if metadata:
        proto = onnx.load_model_from_string(data)
        for k, v in metadata.items():
            entry = proto.metadata_props.add()
            entry.key, entry.value = str(k), str(v)
        data = proto.SerializeToString()
    obs = parity_observations(policy.model)
    with torch.no_grad():
        expected = policy(obs)

    def check() -> dict[str, Any]:
        try:
            onnx.checker.check_model(onnx.load_model_from_string(data))
        except Exception as e:  # noqa: BLE001
            raise ExportError(f"the exported ONNX file {path} does not pass onnx.checker: {e}") from None
        try:
            sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
            (out,) = sess.run(["action"], {"obs": obs.numpy()})
        except Exception as e:  # noqa: BLE001
            raise ExportError(f"onnxruntime cannot run the exported policy {path}: {e}") from None
        return _compare(expected, torch.from_numpy(out), discrete, path, "onnx")

    report = _checked(check)
    write_atomic(path, data, what="ONNX policy", retry="export again")
    report.update(opset=opset, exporter=exporter)
    return report


# ---------------------------------------------------------------------------- TorchScript
def export_torchscript(model: ActorCritic, path: str | Path, action_space: Any = None,
                       metadata: dict[str, str] | None = None) -> dict[str, Any]:
    """Write the deterministic policy as a traced TorchScript module (``torch.jit.load`` reads it).

    ``action_space`` and ``metadata`` as in :func:`export_onnx`; the metadata goes into the extra file
    ``metadata.json`` of the archive.
    """
    path = _prepare_path(path)
    policy = _cpu_policy(model, action_space)
    discrete = _discrete(policy.model)
    dummy = parity_observations(policy.model, n=2, seed=1)
    try:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            traced = torch.jit.trace(policy, (dummy,), check_trace=False)
            buf = io.BytesIO()
            extra = {"metadata.json": json.dumps(metadata, indent=1)} if metadata else None
            torch.jit.save(traced, buf, _extra_files=extra)
            data = buf.getvalue()
    except Exception as e:  # noqa: BLE001
        raise ExportError(f"TorchScript export to {path} failed: {type(e).__name__}: {e}") from None

    obs = parity_observations(policy.model)

    def check() -> dict[str, Any]:
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            expected = policy(obs)
            try:
                got = torch.jit.load(io.BytesIO(data), map_location="cpu")(obs)
            except Exception as e:  # noqa: BLE001
                raise ExportError(f"the exported TorchScript file {path} cannot be loaded and run: {e}") from None
        return _compare(expected, got, discrete, path, "torchscript")

    report = _checked(check)
    write_atomic(path, data, what="TorchScript policy", retry="export again")
    return report


# ---------------------------------------------------------------------------- run directories
def export_run(
    run_dir: str | Path,
    onnx: bool = True,
    torchscript: bool = True,
    out_dir: str | Path | None = None,
    opset: int = 17,
    env: Any = None,
    which: str = "last",
) -> list[dict[str, Any]]:
    """Export ``run_dir/checkpoints/last.pt`` to ``policy.onnx`` / ``policy.pt`` (in ``out_dir`` or the run dir).

    ``which="best"`` exports ``checkpoints/best.pt`` to ``policy_best.onnx`` / ``policy_best.pt``.

    ``env`` is only needed for runs trained on a custom (non-registered) environment factory.
    Returns one parity report per written file.
    """
    from reciperl.io.rundir import artefact_name, run_checkpoint
    from reciperl.policies import load

    if not (onnx or torchscript):
        raise ValueError("nothing to export: enable onnx and/or torchscript")
    run_dir = Path(run_dir)
    if onnx:
        _require_onnx()  # fail before the (slower) checkpoint load
    policy = load(run_checkpoint(run_dir, which))  # the policy spec rebuilds the model: no env is needed (``env`` is kept for old callers)
    dest = Path(out_dir) if out_dir is not None else run_dir
    meta = policy_metadata(policy)
    reports: list[dict[str, Any]] = []
    if onnx:
        reports.append(export_onnx(policy.model, dest / artefact_name("policy.onnx", which), opset=opset,
                                   action_space=policy.action_space, metadata=meta))
    if torchscript:
        reports.append(export_torchscript(policy.model, dest / artefact_name("policy.pt", which),
                                          action_space=policy.action_space, metadata=meta))
    return reports
