"""Checkpoint I/O: the Orbax `CheckpointManager` directories that `llt train` writes and `load_model` reads.

A checkpoint directory holds one folder per kept step with the items `params`, `opt_state` and `meta`
(JSON: model config, checksums, trainer state). Orbax returns silently wrong values for overwritten bytes,
so `meta` stores a SHA-256 of every array item and reading checks it. Its own namespace so that
`import llt_jax` does not load Orbax; `llt_jax.load_model` imports it when called.
"""

from __future__ import annotations

import hashlib
import pathlib
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from ._model import LLTConfig, abstract_params

# A checkpoint directory is an Orbax `CheckpointManager` directory (written by `training/learn/train.py`); every
# step holds the items `params`, `opt_state` and `meta` (JSON: model config, checksums, trainer state).
# Orbax returns silently wrong values for overwritten bytes, so `meta` stores a SHA-256 of every array item
# and reading checks it.

CHECKPOINT_FORMAT = 1


def tree_checksum(tree: Any) -> str:
    """SHA-256 over the leaves of a pytree (paths, shapes, dtypes and bytes), in a fixed order."""
    digest = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.ascontiguousarray(np.asarray(leaf))
        digest.update(f"{jax.tree_util.keystr(path)}|{a.dtype.str}|{a.shape}|".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


def _checkpoint_step(path: pathlib.Path) -> tuple[pathlib.Path, int | None]:
    """(manager directory, step or None for latest) of a checkpoint directory or one of its step dirs."""
    if not path.exists():
        raise FileNotFoundError(f"checkpoint directory {path} does not exist")
    if (path / "meta").is_dir() and path.name.isdigit():
        return path.parent, int(path.name)
    return path, None


def read_checkpoint_meta(directory: str | pathlib.Path, step: int | None = None) -> tuple[int, dict]:
    """(step, meta dict) of the given or latest step of a checkpoint directory."""
    directory = pathlib.Path(directory).resolve()
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False)) as mngr:
        step = mngr.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no checkpoint found in {directory}")
        try:
            meta = mngr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore())).meta
        except Exception as err:  # orbax raises many kinds; name the directory instead
            raise ValueError(
                f"checkpoint {directory / str(step)} is damaged: cannot read meta ({err})"
            ) from err
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT or "model_config" not in meta:
        raise ValueError(f"checkpoint {directory / str(step)}: meta is not an llt-jax checkpoint (format 1)")
    return step, meta


def restore_items(directory: str | pathlib.Path, step: int, abstract: dict[str, Any], meta: dict) -> dict:
    """Restore the array items named in `abstract` (name -> pytree of ShapeDtypeStruct) and check their
    checksums against `meta`; errors name the step directory and what is wrong."""
    directory = pathlib.Path(directory).resolve()
    where = directory / str(step)
    args = {name: ocp.args.StandardRestore(tree) for name, tree in abstract.items()}
    with ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(create=False)) as mngr:
        try:
            restored = mngr.restore(step, args=ocp.args.Composite(**args))
        except Exception as err:
            raise ValueError(f"checkpoint {where} is damaged or from another model config: {err}") from err
    out = {}
    for name in abstract:
        expected = meta.get("checksums", {}).get(name)
        if expected is None:
            raise ValueError(f"checkpoint {where}: meta has no checksum for item {name!r}")
        if tree_checksum(restored[name]) != expected:
            raise ValueError(f"checkpoint {where} is damaged: checksum of {name!r} does not match its meta")
        out[name] = restored[name]
    return out


# Options added after checkpoint format 1, with the value that checkpoints written before them meant.
_ADDED_OPTIONS = {"frame_differences": False, "odometry": False, "imu": False, "rate_input": False}


def stored_model_config(d: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's `model_config` dict with the options it predates filled in as they were then."""
    return {**_ADDED_OPTIONS, **d}


def restore_params(path: str | pathlib.Path) -> tuple[LLTConfig, Any]:
    """(config, params) of the latest (or the named) step of a checkpoint directory."""
    directory, step = _checkpoint_step(pathlib.Path(path))
    step, meta = read_checkpoint_meta(directory, step)
    config = LLTConfig.from_dict(stored_model_config(meta["model_config"]))
    _, abstract = abstract_params(config)
    one_device = jax.sharding.SingleDeviceSharding(jax.devices()[0])  # whatever the training run used
    abstract = jax.tree_util.tree_map(
        lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=one_device), abstract
    )
    params = restore_items(directory, step, {"params": abstract}, meta)["params"]
    return config, params
