"""Checkpoints of a training run read back: the configs a run was started with (`stored_configs`, what a
resumed run continues with), the newest intact step (`restore_intact`, damaged newer steps skipped), the
check that a resumed run has the same settings, fine-tuning weights merged into a new model
(`merge_init`), and the host copy of replicated arrays the trainer saves (`host`)."""

from __future__ import annotations

import json
import os
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from llt_jax.checkpoint import read_checkpoint_meta, restore_items, stored_model_config
from llt_jax.model import LLTConfig
from training.learn.config import TrainConfig


def merge_init(fresh: Any, given: Any) -> tuple[Any, list[str]]:
    """Fine-tuning weights: `given`'s leaves where `fresh` (a new model's params) has the same path and
    shape, zeros for the leaves `given` lacks (a new input's embedding: it then adds nothing, so the
    model starts as the given one). Returns (params, the zeroed paths); raises where a shape differs."""
    given_leaves = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_leaves_with_path(given)}
    fresh_paths = {jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_leaves_with_path(fresh)}
    unused = sorted(set(given_leaves) - fresh_paths)
    if unused:
        raise ValueError(f"the initial weights hold parameters this model has not: {', '.join(unused[:4])}")
    added: list[str] = []

    def pick(path, x):
        name = jax.tree_util.keystr(path)
        if name not in given_leaves:
            added.append(name)
            return jnp.zeros(np.shape(x), jnp.float32)
        if np.shape(given_leaves[name]) != np.shape(x):
            raise ValueError(
                f"the initial weights' {name} is {np.shape(given_leaves[name])}, this model's {np.shape(x)} "
                "(another model size?)"
            )
        return jnp.asarray(given_leaves[name], jnp.float32)

    return jax.tree_util.tree_map_with_path(pick, fresh), added


def host(tree: Any) -> Any:
    """Host (numpy) copy of a pytree of replicated arrays, also when they span several processes."""

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            x = x.addressable_data(0)
        return np.asarray(x)

    return jax.tree_util.tree_map(one, tree)


_ADDED_TRAIN_OPTIONS = {"max_steps": 0}


_ADDED_AUGMENT_OPTIONS = {"rates": [], "rate_fraction": 0.5}


def stored_train_config(d: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's `train_config` dict with the options it predates filled in as they were then (also
    inside `augment`)."""
    out = {**_ADDED_TRAIN_OPTIONS, **d}
    if isinstance(out.get("augment"), dict):
        out["augment"] = {**_ADDED_AUGMENT_OPTIONS, **out["augment"]}
    return out


def check_same_config(directory: pathlib.Path, meta: dict, model_config: LLTConfig, config: TrainConfig):
    want = {
        "model_config": json.loads(model_config.to_json()),
        "train_config": json.loads(json.dumps(config.as_dict())),
    }
    for name, value in want.items():
        have = meta.get(name, {})
        if name == "model_config":
            have = stored_model_config(have)
        else:
            have = stored_train_config(have)
        diff = sorted(k for k in set(have) | set(value) if have.get(k) != value.get(k))
        if diff:
            details = ", ".join(f"{k}: checkpoint {have.get(k)!r} vs now {value.get(k)!r}" for k in diff)
            raise ValueError(
                f"checkpoint {directory} was written with another {name.replace('_', ' ')} ({details})"
            )


def step_metas(out_dir, steps):
    """`(step, meta, None)` for each step whose meta reads, `(step, None, problem)` for the others, in the
    order of `steps`."""
    for step in steps:
        try:
            yield step, read_checkpoint_meta(out_dir, step)[1], None
        except ValueError as err:
            yield step, None, str(err)


def stored_configs(out_dir: str | os.PathLike) -> tuple[LLTConfig, TrainConfig] | None:
    """The model and train configs of the newest checkpoint step in `out_dir` whose meta reads (what
    `llt train --resume` continues with), or None where `out_dir` holds no checkpoint yet."""
    path = pathlib.Path(out_dir)
    steps = sorted((int(p.name) for p in path.glob("*") if p.name.isdigit() and p.is_dir()), reverse=True)
    if not steps:
        return None
    problems = []
    for _, meta, problem in step_metas(path, steps):
        if meta is not None:
            model_config = LLTConfig.from_dict(stored_model_config(meta["model_config"]))
            return model_config, TrainConfig(**stored_train_config(meta["train_config"]))
        problems.append(problem)
    raise ValueError(f"no readable checkpoint in {out_dir}: " + "; ".join(problems))


def restore_intact(mngr, out_dir, abstract, model_config, config, say):
    """(step, meta, restored items) of the newest checkpoint step that reads back intact; damaged newer
    steps are skipped with a line to `say`. A config mismatch is an error, not damage."""
    steps = sorted(mngr.all_steps(), reverse=True)
    problems = []
    for step, meta, problem in step_metas(out_dir, steps):
        if meta is None:
            problems.append(problem)
        else:
            check_same_config(out_dir, meta, model_config, config)
            try:
                restored = restore_items(out_dir, step, abstract, meta)
            except ValueError as err:
                problems.append(str(err))
            else:
                for damaged in steps[: steps.index(step)]:  # the run writes these steps again
                    mngr.delete(damaged)
                return step, meta, restored
        if say is not None and step != steps[-1]:
            say(f"{problems[-1]}; resuming from the step before instead")
    raise ValueError(f"no intact checkpoint to resume from in {out_dir}: " + "; ".join(problems))
