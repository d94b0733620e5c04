"""The learner's per-iteration checkpoint: safetensors + JSON, no pickle, written atomically.

Layout of a checkpoint directory:

    checkpoint_dir/
      manifest.json                 written last (tmp file + os.replace): the last complete iteration
      iteration_000003/             one directory per kept iteration, renamed into place when complete
        learner.safetensors         actor.*, critic.*, optimizer.<param>.<slot>, rng.value_generator, visited,
                                    pending.* (the last update's samples whose value fit had not run yet)
        learner.json                iteration, update count, optimiser param groups, numpy RNG, extras,
                                    the pending fit's loop numbers and policy-step stats
        curriculum.safetensors      the curriculum node's state (written by it via /curriculum/checkpoint)
        value_fit_published         (empty) written once the pending fit ran and its stats went out, so
                                    a resume runs that fit again without publishing its stats twice

A run killed at any moment leaves either the old manifest (pointing at a complete directory) or the
new one; `load_checkpoint` follows the manifest only, so it resumes at the last complete iteration.
The manifest holds the SHA-256 of every file of its directory; `latest_checkpoint` checks them, so a
changed byte is named before anything loads (manifests from before the sums are read as they are).
A write that fails (a full disk, no permission) leaves no `.tmp` and the previous checkpoint in force.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from goid_curriculum.common.policy import GaussianActor
from learner_node.critic import critic_kind, make_critic
from learner_node.trpo import RolloutSamples

FORMAT = "goid_curriculum.learner.v1"
MANIFEST = "manifest.json"
LEARNER_TENSORS = "learner.safetensors"
LEARNER_JSON = "learner.json"
PENDING_PUBLISHED = "value_fit_published"
KEEP = 2  # complete iteration directories kept (the manifest's and the one before)


class CheckpointError(ValueError):
    """A checkpoint directory that cannot be read; the message names the file and the problem."""


@dataclass
class LearnerState:
    """Everything the learner needs to continue a run after iteration `iteration`."""

    iteration: int  # last complete outer iteration
    updates: int  # TRPO updates so far (= the published policy version)
    actor: GaussianActor
    critic: torch.nn.Module  # ValueFunction or LinearFeatureBaseline
    optimizer: torch.optim.Optimizer | None  # None for the linear baseline
    value_generator: torch.Generator  # the value fit's minibatch order
    numpy_rng: np.random.Generator
    visited: np.ndarray  # (N, goal_dim) achieved goals of the last iteration, for the next request
    extra: dict[str, Any] = field(default_factory=dict)  # JSON-able: samples so far, elapsed, parameters
    # The last update's samples whose value fit runs during the next collect (the critic, its optimiser
    # and value_generator are from before that fit), with its JSON-able loop numbers and stats.
    pending_samples: RolloutSamples | None = None
    pending_record: dict[str, Any] | None = None
    pending_published: bool = False  # that fit's stats went out before the run stopped


def iteration_dir_name(iteration: int) -> str:
    """Directory of one iteration's checkpoint: iteration_000003."""
    return f"iteration_{iteration:06d}"


def optimizer_tensors(optimizer: torch.optim.Optimizer | None) -> tuple[dict[str, torch.Tensor], list[dict]]:
    """The optimiser's per-parameter state as named tensors, and its param groups as JSON-able dicts."""
    if optimizer is None:
        return {}, []
    state = optimizer.state_dict()
    tensors = {}
    for index, slots in state["state"].items():
        for slot, value in slots.items():
            tensors[f"optimizer.{index}.{slot}"] = torch.as_tensor(value).detach().clone().contiguous()
    return tensors, state["param_groups"]


def load_optimizer_tensors(optimizer: torch.optim.Optimizer | None, tensors: dict[str, torch.Tensor],
                           param_groups: list[dict]) -> None:
    """Inverse of `optimizer_tensors`."""
    if optimizer is None:
        return
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        if name.startswith("optimizer."):
            _, index, slot = name.split(".", 2)
            state.setdefault(int(index), {})[slot] = value
    optimizer.load_state_dict({"state": state, "param_groups": param_groups})


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_checkpoint(checkpoint_dir: str | Path, state: LearnerState,
                    before_commit: Any = None) -> Path:
    """Write iteration `state.iteration` into checkpoint_dir atomically; returns its directory.

    `before_commit(tmp_dir)` runs after the learner's files are written into the temporary directory
    and before it is renamed into place (the learner node asks the curriculum to save there).
    The manifest is replaced last, so a crash anywhere leaves the previous checkpoint in force.
    CheckpointError (one line) when a file cannot be written; nothing of the attempt is left.
    """
    root = Path(checkpoint_dir)
    final = root / iteration_dir_name(state.iteration)
    tmp = root / (final.name + ".tmp")
    try:
        return _save(root, final, tmp, state, before_commit)
    except (OSError, SafetensorError) as error:
        shutil.rmtree(tmp, ignore_errors=True)
        for partial in (root / (MANIFEST + ".tmp"), tmp / (LEARNER_JSON + ".tmp")):
            partial.unlink(missing_ok=True)
        reason = getattr(error, "strerror", None) or str(error).splitlines()[0]
        kept = latest_iteration(root)
        raise CheckpointError(f"cannot write the checkpoint of iteration {state.iteration} in {root} ({reason}); "
                              + (f"the checkpoint of iteration {kept} is kept" if kept else "none is kept yet")
                              ) from None


def latest_iteration(root: Path) -> int | None:
    """The iteration the manifest names, None without a readable one."""
    try:
        return int(json.loads((root / MANIFEST).read_text())["iteration"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _save(root: Path, final: Path, tmp: Path, state: LearnerState, before_commit: Any) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()

    tensors = {f"actor.{k}": v.detach().contiguous().clone() for k, v in state.actor.state_dict().items()}
    tensors.update({f"critic.{k}": v.detach().contiguous().clone() for k, v in state.critic.state_dict().items()})
    optim, param_groups = optimizer_tensors(state.optimizer)
    tensors.update(optim)
    tensors["rng.value_generator"] = state.value_generator.get_state()
    tensors["visited"] = torch.as_tensor(np.asarray(state.visited, dtype=np.float32))
    if state.pending_samples is not None:
        tensors.update({f"pending.{name}": value.contiguous()
                        for name, value in state.pending_samples._asdict().items()})
    save_file(tensors, str(tmp / LEARNER_TENSORS), metadata={"format": FORMAT})
    meta = {
        "format": FORMAT,
        "iteration": state.iteration,
        "updates": state.updates,
        "obs_dim": state.actor.obs_dim,
        "act_dim": state.actor.act_dim,
        "actor_hidden_sizes": list(state.actor.hidden_sizes),
        "value_baseline": critic_kind(state.critic),
        "critic_hidden_sizes": ([m.out_features for m in state.critic.net if isinstance(m, torch.nn.Linear)][:-1]
                                if critic_kind(state.critic) == "mlp" else []),
        "optimizer_param_groups": param_groups,
        "numpy_rng": state.numpy_rng.bit_generator.state,
        "extra": state.extra,
        "pending": state.pending_record,
    }
    write_json_atomic(tmp / LEARNER_JSON, meta)
    if before_commit is not None:
        before_commit(tmp)
    sums = {path.name: file_sha256(path) for path in sorted(tmp.iterdir()) if path.is_file()}
    fsync_dir(tmp)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    write_json_atomic(root / MANIFEST, {"format": FORMAT, "iteration": state.iteration,
                                        "directory": final.name, "sha256": sums})
    # Keep the newest KEEP complete directories; everything older (and stale .tmp dirs) goes.
    complete = sorted(p for p in root.glob("iteration_*") if p.is_dir() and not p.name.endswith(".tmp"))
    for old in complete[:-KEEP]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def mark_pending_fit_published(directory: str | Path) -> None:
    """Note in an iteration's checkpoint that its pending value fit ran and published its stats."""
    try:
        (Path(directory) / PENDING_PUBLISHED).touch()
    except OSError:
        pass  # the directory was rotated away: nothing will resume from it


def write_json_atomic(path: Path, content: Any) -> None:
    """Write JSON to path via a temporary file and os.replace, so readers see old or new, never half."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(content, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def fsync_dir(path: Path) -> None:
    """Flush a directory's entries to disk (best effort; some file systems refuse)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def latest_checkpoint(checkpoint_dir: str | Path) -> Path | None:
    """The directory the manifest points at, or None when there is no complete checkpoint yet."""
    root = Path(checkpoint_dir)
    manifest = root / MANIFEST
    if not manifest.is_file():
        return None
    try:
        content = json.loads(manifest.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{manifest}: cannot be read as JSON ({error})") from None
    if not isinstance(content, dict) or content.get("format") != FORMAT:
        raise CheckpointError(f"{manifest}: not a {FORMAT} manifest")
    name = content.get("directory")
    if not isinstance(name, str) or not name.startswith("iteration_") or "/" in name or name.endswith(".tmp"):
        raise CheckpointError(f"{manifest}: directory {name!r} is not an iteration directory of it")
    directory = root / name
    for needed in (LEARNER_TENSORS, LEARNER_JSON):
        if not (directory / needed).is_file():
            raise CheckpointError(f"{manifest} points at {directory}, which has no {needed}")
    sums = content.get("sha256")
    if isinstance(sums, dict):
        for file_name, expected in sorted(sums.items()):
            if not isinstance(file_name, str) or "/" in file_name or file_name in ("", ".", ".."):
                raise CheckpointError(f"{manifest}: {file_name!r} is not a file name of its directory")
            path = directory / file_name
            if not path.is_file():
                raise CheckpointError(f"{path} is missing (the manifest lists it)")
            if file_sha256(path) != expected:
                raise CheckpointError(f"{path} has changed since it was written (its SHA-256 is not the "
                                      f"manifest's); resume from a copy of the run, or delete the manifest "
                                      f"to start the run again")
    return directory


def load_checkpoint(directory: str | Path, optimizer_factory: Any) -> LearnerState:
    """Rebuild the learner's state from one iteration directory.

    `optimizer_factory(critic)` makes the critic's optimiser before its state is loaded.
    """
    directory = Path(directory)
    meta, tensors = read_learner_files(directory)
    try:
        return _state_from(directory, meta, tensors, optimizer_factory)
    except (KeyError, TypeError, ValueError, RuntimeError) as error:  # a learner.json or tensor of the wrong shape
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise CheckpointError(f"{directory}: the learner's files do not fit together ({reason[:200]})") from None


def read_learner_files(directory: Path) -> tuple[dict, dict[str, torch.Tensor]]:
    """learner.json and the tensors of learner.safetensors; CheckpointError naming the file that does not read."""
    path = directory / LEARNER_JSON
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise CheckpointError(f"{path}: cannot be read as JSON ({error})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} file")
    path = directory / LEARNER_TENSORS
    try:
        tensors = load_file(str(path))
    except (OSError, SafetensorError, ValueError) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise CheckpointError(f"{path}: not a readable safetensors file ({reason[:160]})") from None
    return meta, tensors


def _state_from(directory: Path, meta: dict, tensors: dict[str, torch.Tensor], optimizer_factory: Any) -> LearnerState:
    actor = GaussianActor(meta["obs_dim"], meta["act_dim"], tuple(meta["actor_hidden_sizes"]))
    actor.load_state_dict({k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")})
    # Checkpoints without value_baseline are from before the linear baseline: an MLP critic.
    critic = make_critic(meta.get("value_baseline", "mlp"), meta["obs_dim"], tuple(meta["critic_hidden_sizes"]))
    critic.load_state_dict({k[len("critic."):]: v for k, v in tensors.items() if k.startswith("critic.")})
    optimizer = optimizer_factory(critic)
    load_optimizer_tensors(optimizer, tensors, meta["optimizer_param_groups"])
    value_generator = torch.Generator()
    value_generator.set_state(tensors["rng.value_generator"])
    numpy_rng = np.random.default_rng()
    numpy_rng.bit_generator.state = meta["numpy_rng"]
    pending_samples = None
    if meta.get("pending") is not None:
        if "pending.episode_steps" not in tensors and "pending.rewards" in tensors:  # an MLP's, before steps
            tensors["pending.episode_steps"] = torch.zeros_like(tensors["pending.rewards"])
        missing = [f"pending.{name}" for name in RolloutSamples._fields if f"pending.{name}" not in tensors]
        if missing:
            raise CheckpointError(f"{directory / LEARNER_TENSORS}: a pending value fit without {missing[0]}")
        pending_samples = RolloutSamples(*(tensors[f"pending.{name}"] for name in RolloutSamples._fields))
    return LearnerState(iteration=int(meta["iteration"]), updates=int(meta["updates"]), actor=actor,
                        critic=critic, optimizer=optimizer, value_generator=value_generator,
                        numpy_rng=numpy_rng, visited=tensors["visited"].numpy(), extra=meta["extra"],
                        pending_samples=pending_samples, pending_record=meta.get("pending"),
                        pending_published=(directory / PENDING_PUBLISHED).is_file())
