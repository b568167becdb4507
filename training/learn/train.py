"""The trainer of the Lower Limb Transformer, top to bottom: data, model and optimiser, restore, step, eval, save.

One function, `train`, in the style of flax's NNX mnist example and big_vision's `train.py`. The data
iterator is a permutation of window starts per epoch (seeded by `seed` and the epoch), so its position is
two integers; the per-step random key is `fold_in(key(seed), step)`. Both are saved with the parameters,
the optimiser state and both configs in an Orbax `CheckpointManager` directory, so a resumed run takes
exactly the steps an uninterrupted one would have taken.

Data parallel: the global batch is sharded over every device of every process along one mesh axis
("data"), the parameters and optimiser state are replicated; XLA inserts the gradient all-reduce. With
`jax.distributed` initialised (the `llt train --coordinator ...` flags) each process feeds its slice of
the global batch. Evaluation runs on a host-local copy of the parameters in every process.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import pathlib
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from kinematics._atomic import atomic_path
from llt_jax._model import LLTConfig, ModelInputs, apply_for, count_params, init_model
from llt_jax.checkpoint import (
    CHECKPOINT_FORMAT,
    read_checkpoint_meta,
    restore_items,
    stored_model_config,
    tree_checksum,
)
from training.data.windows import (
    AugmentConfig,
    Frames,
    augment,
    emulate_rates,
    features_of,
    gather,
    imu_inputs,
    rate_patterns,
    window_starts,
)
from training.learn.losses import llt_loss


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides the result of a run (the time budget does not: it only stops it early)."""

    batch_size: int = 64
    learning_rate: float = 2e-3
    schedule: str = "cosine"
    """'cosine' (linear warm-up then cosine decay to 1 % over all steps) or 'constant'."""
    warmup_steps: int = 200
    epochs: int = 30
    stride: int = 5
    """Frames between the starts of consecutive training windows."""
    turn_weight: float = 1.0
    """λ of the paper's eq. 1."""
    drift_weight: float = 0.0
    """μ of the drift term (0 = off)."""
    grad_clip: float = 1.0
    eval_every: int = 200
    """Steps between validation passes (and checkpoints)."""
    patience: int = 0
    """Early stopping: stop after this many validation passes without improvement (0 = never)."""
    seed: int = 0
    augment: AugmentConfig = AugmentConfig()
    max_steps: int = 0
    """The schedule's length in steps where fewer than `epochs` take (0 = all epochs); unlike the
    command's `--max-steps`, which stops a run early, this shortens the learning-rate schedule too."""

    def __post_init__(self):
        if isinstance(self.augment, dict):
            object.__setattr__(self, "augment", AugmentConfig(**self.augment))
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"TrainConfig: schedule must be 'cosine' or 'constant', not {self.schedule!r}")
        if self.batch_size < 1 or self.epochs < 1 or self.eval_every < 1 or self.max_steps < 0:
            raise ValueError(
                f"TrainConfig: batch_size, epochs and eval_every must be positive, max_steps 0 or positive ({self})"
            )

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS = {
    # Chosen over the paper's settings because it trained this model better (docs/training.md): a smaller
    # lr with warm-up and cosine decay, and a larger batch.
    "default": TrainConfig(),
    # Paper §3.2.3: Adam, lr 1e-2, batch 32, up to 30 epochs with early stopping.
    "paper": TrainConfig(batch_size=32, learning_rate=1e-2, schedule="constant", warmup_steps=0, patience=5),
    # A small model in about two minutes on 2 CPU cores (docs/training.md, "--preset quick"): fewer,
    # sparser windows, a short warm-up and frequent validation.
    "quick": TrainConfig(
        batch_size=32,
        learning_rate=3e-3,
        warmup_steps=50,
        epochs=40,
        stride=10,
        eval_every=200,
        max_steps=4000,
    ),
}

MODEL_PRESETS = {
    # The model a preset trains where it differs from `LLTConfig()`; size flags override it.
    # The shipped model's (session 5: the odometry inputs won on validation, REPRODUCE.md).
    "default": LLTConfig(odometry=True),
    "quick": LLTConfig(
        d_foot=32, foot_layers=1, fusion_layers=1, heads=4, ffn_factor=2, mlp_hidden=64, odometry=True
    ),
}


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


class TrainState(NamedTuple):
    params: Any
    opt_state: Any
    step: jax.Array


def make_optimizer(config: TrainConfig, total_steps: int) -> optax.GradientTransformation:
    if config.schedule == "cosine":
        lr = optax.warmup_cosine_decay_schedule(
            0.0,
            config.learning_rate,
            min(config.warmup_steps, max(total_steps - 1, 1)),
            max(total_steps, 2),
            end_value=config.learning_rate * 0.01,
        )
    else:
        lr = config.learning_rate
    return optax.chain(optax.clip_by_global_norm(config.grad_clip), optax.adam(lr))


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


def _check_same_config(directory: pathlib.Path, meta: dict, model_config: LLTConfig, config: TrainConfig):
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


def _step_metas(out_dir, steps):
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
    for _, meta, problem in _step_metas(path, steps):
        if meta is not None:
            model_config = LLTConfig.from_dict(stored_model_config(meta["model_config"]))
            return model_config, TrainConfig(**stored_train_config(meta["train_config"]))
        problems.append(problem)
    raise ValueError(f"--resume: no readable checkpoint in {out_dir}: " + "; ".join(problems))


def _restore_intact(mngr, out_dir, abstract, model_config, config, say):
    """(step, meta, restored items) of the newest checkpoint step that reads back intact; damaged newer
    steps are skipped with a line to `say`. A config mismatch is an error, not damage."""
    steps = sorted(mngr.all_steps(), reverse=True)
    problems = []
    for step, meta, problem in _step_metas(out_dir, steps):
        if meta is None:
            problems.append(problem)
        else:
            _check_same_config(out_dir, meta, model_config, config)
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


def evaluate_windows(
    model_config: LLTConfig,
    params,
    frames: Frames,
    starts: np.ndarray,
    batch_size: int = 256,
    turn_weight: float = 1.0,
) -> dict[str, float]:
    """Validation figures over windows (no augmentation): mean loss and per-frame speed / turn-rate MAE."""
    if len(starts) == 0:
        return {}
    sums = np.zeros(4)
    batch_size = min(batch_size, len(starts))
    for i in range(0, len(starts), batch_size):
        rows = starts[i : i + batch_size]
        batch = gather(frames, np.pad(rows, (0, batch_size - len(rows)), mode="edge"), model_config.window)
        batch["label_valid"][len(rows) :] = False  # padding rows (one compiled shape) count for nothing
        feats, vis, imu, imu_valid = _features(batch)
        sums += np.asarray(
            _eval_step(
                model_config,
                turn_weight,
                params,
                feats,
                vis,
                batch["labels"],
                batch["label_valid"],
                batch["dt"],
                imu,
                imu_valid,
            )
        )
    count = max(sums[3], 1.0)
    return {
        "val_loss": sums[0] / count,
        "val_speed_mae_mps": sums[1] / count,
        "val_angular_mae_radps": sums[2] / count,
    }


# The rigid fit and the network are compiled separately: one program with both takes several times longer
# to compile on the CPU than the two apart, and the fit is shared by training and evaluation.
def model_inputs(batch) -> tuple:
    """(features, visible, imu, imu_valid) of a batch: the fits, and the IMU stream (None, None without)."""
    return (*features_of(batch), *imu_inputs(batch))


_features = jax.jit(model_inputs)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _augmented_features(
    augment_config: AugmentConfig, patterns: tuple, camera_targets: bool, key: jax.Array, batch
):
    """The augmented model inputs of a training batch, its targets (labels, label_valid, dt) and each
    window's camera frame interval: in the windows emulated at another camera rate (`emulate_rates`)
    the targets are lagged, or the camera's own (`camera_targets`, a model with `rate_input`)."""
    inputs = model_inputs(augment(key, batch, augment_config))
    targets = (batch["labels"], batch["label_valid"], batch["dt"])
    return emulate_rates(
        jax.random.fold_in(key, 2), inputs, targets, patterns, augment_config.rate_fraction, camera_targets
    )


def _model_inputs(model_config: LLTConfig, imu, imu_valid, frame_interval=None) -> ModelInputs:
    """The model's optional inputs (the IMU stream, the camera's frame interval) that `model_config` takes."""
    return ModelInputs(imu=imu, imu_valid=imu_valid, frame_interval=frame_interval).for_model(model_config)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _eval_step(
    model_config: LLTConfig,
    turn_weight: float,
    params,
    feats,
    vis,
    labels,
    valid,
    dt,
    imu=None,
    imu_valid=None,
):
    pred = apply_for(model_config)(params, feats, vis, inputs=_model_inputs(model_config, imu, imu_valid))
    terms = llt_loss(pred, labels, valid, dt, model_config.label_scale, turn_weight)
    valid = valid.astype(pred.dtype)
    speed_err = jnp.abs(jnp.linalg.norm(pred[..., :2], axis=-1) - jnp.linalg.norm(labels[..., :2], axis=-1))
    turn_err = jnp.abs(pred[..., 2] - labels[..., 2]) / dt
    n = jnp.sum(valid)
    return jnp.stack([terms.total * n, jnp.sum(speed_err * valid), jnp.sum(turn_err * valid), n])


@functools.partial(jax.jit, static_argnums=(0, 1, 2), donate_argnums=3)
def _train_step(
    model_config: LLTConfig,
    config: TrainConfig,
    total_steps: int,
    state: TrainState,
    feats,
    vis,
    labels,
    valid,
    dt,
    imu=None,
    imu_valid=None,
    frame_interval=None,
):
    """One optimiser step on a (sharded) batch of windows: loss, gradient, Adam update."""
    apply_fn = apply_for(model_config)

    def loss_fn(params):
        pred = apply_fn(params, feats, vis, inputs=_model_inputs(model_config, imu, imu_valid, frame_interval))
        terms = llt_loss(
            pred, labels, valid, dt, model_config.label_scale, config.turn_weight, config.drift_weight
        )
        return terms.total, terms

    (_, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    updates, opt_state = make_optimizer(config, total_steps).update(grads, state.opt_state, state.params)
    return TrainState(optax.apply_updates(state.params, updates), opt_state, state.step + 1), terms


def train(
    train_frames: Frames,
    val_frames: Frames | None,
    out_dir: str | os.PathLike,
    model_config: LLTConfig | None = None,
    config: TrainConfig | None = None,
    *,
    resume: bool = False,
    minutes: float | None = None,
    max_steps: int | None = None,
    progress: bool = True,
    log: Callable[[dict], None] | None = None,
    devices: Any = None,
    say: Callable[[str], None] | None = None,
    init_params: Any = None,
) -> dict[str, Any]:
    """Train (or resume) and keep checkpoints in `out_dir`; returns the last logged record with
    `stopped` (why the run ended: "finished", "max steps", "time budget", "early stopping" or
    "interrupted") and `total_steps`.

    `minutes` stops the run (after a checkpoint) when the wall-clock budget is spent; `max_steps` stops it
    after that many steps in total (both leave a resumable checkpoint). Ctrl-C (SIGINT, in the main
    thread) stops it after the current step with a checkpoint; a second Ctrl-C stops at once. `log`
    receives every evaluation record (the command writes them to a JSON-lines file). `devices` (default:
    all of them) are the devices the batch is sharded over. `say` gets one line on what bounds the run
    and one per damaged checkpoint skipped on resume. `init_params` (a params tree of `model_config`'s
    shapes, e.g. `load_model(...)[1]`) starts a new run from those weights instead of a random init
    (fine-tuning; a resumed run continues from its own checkpoint).
    """
    import signal
    import threading

    interrupted = threading.Event()
    previous_handler = None
    # One process only: with several (jax.distributed), one interrupted process would stop while the
    # others wait in a collective; there Ctrl-C stops the run as before, and --resume continues it.
    if threading.current_thread() is threading.main_thread() and jax.process_count() == 1:

        def on_sigint(signum, frame):
            if interrupted.is_set():  # a second Ctrl-C: stop now, without a checkpoint
                raise KeyboardInterrupt
            interrupted.set()

        previous_handler = signal.signal(signal.SIGINT, on_sigint)
    try:
        return _train(
            train_frames,
            val_frames,
            out_dir,
            model_config,
            config,
            resume=resume,
            minutes=minutes,
            max_steps=max_steps,
            progress=progress,
            log=log,
            devices=devices,
            say=say,
            interrupted=interrupted,
            init_params=init_params,
        )
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)


def _train(
    train_frames: Frames,
    val_frames: Frames | None,
    out_dir: str | os.PathLike,
    model_config: LLTConfig | None,
    config: TrainConfig | None,
    *,
    resume: bool,
    minutes: float | None,
    max_steps: int | None,
    progress: bool,
    log: Callable[[dict], None] | None,
    devices: Any,
    say: Callable[[str], None] | None,
    interrupted: Any,
    init_params: Any = None,
) -> dict[str, Any]:
    import orbax.checkpoint as ocp
    from tqdm.auto import tqdm

    model_config = LLTConfig() if model_config is None else model_config
    config = TrainConfig() if config is None else config
    out_dir = pathlib.Path(out_dir).resolve()
    t_start = time.monotonic()
    window = model_config.window
    is_main = jax.process_index() == 0

    # --- data -------------------------------------------------------------------------------------------
    starts = window_starts(train_frames, window, config.stride)
    steps_per_epoch = len(starts) // config.batch_size
    if steps_per_epoch == 0:
        raise ValueError(
            f"training data has {len(starts)} windows of {window} frames, fewer than one batch of {config.batch_size}"
        )
    total_steps = steps_per_epoch * config.epochs
    if config.max_steps:
        total_steps = min(total_steps, config.max_steps)
    val_starts = (
        window_starts(val_frames, window, window) if val_frames is not None else np.zeros(0, np.int64)
    )
    data_fps = 1.0 / float(np.median(train_frames.dt))  # the model's rate: the data's
    patterns = rate_patterns(config.augment.rates, data_fps) if config.augment.rate_fraction > 0 else ()
    if model_config.rate_input and not patterns:
        raise ValueError(
            "a model with the frame-interval input (--rate-input) needs windows emulated at a camera rate "
            f"below the data's {data_fps:.3g} fps (--rates, e.g. 15 25, and --rate-fraction above 0): "
            "without them that input is never trained"
        )

    def batch_starts(step: int) -> np.ndarray:
        epoch, index = divmod(step, steps_per_epoch)
        order = np.random.default_rng([config.seed, epoch]).permutation(len(starts))
        return starts[order[index * config.batch_size : (index + 1) * config.batch_size]]

    # --- devices --------------------------------------------------------------------------------------------
    devices = np.asarray(jax.devices() if devices is None else devices)
    if config.batch_size % len(devices):
        raise ValueError(f"batch size {config.batch_size} is not divisible by the {len(devices)} devices")
    mesh = jax.sharding.Mesh(devices, ("data",))
    data_sharding = NamedSharding(mesh, P("data"))
    replicated = NamedSharding(mesh, P())
    per_process = config.batch_size // jax.process_count()

    def device_batch(step: int) -> dict[str, jax.Array]:
        rows = batch_starts(step)[jax.process_index() * per_process : (jax.process_index() + 1) * per_process]
        local = gather(train_frames, rows, window)
        return {
            k: jax.make_array_from_process_local_data(data_sharding, v, (config.batch_size,) + v.shape[1:])
            for k, v in local.items()
        }

    # --- model and optimiser ----------------------------------------------------------------------------------
    _, params = init_model(model_config, jax.random.key(config.seed))
    if init_params is not None:  # fine-tuning: the given weights, a new optimiser state and schedule
        params, added = merge_init(params, init_params)
        if added and say is not None and is_main:
            say(f"new inputs start at zero (the given model's output unchanged): {', '.join(added)}")
    tx = make_optimizer(config, total_steps)
    opt_state = tx.init(params)
    step, best, bad_evals, record = 0, math.inf, 0, {}

    # --- restore ----------------------------------------------------------------------------------------------
    options = ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
    mngr = ocp.CheckpointManager(out_dir, options=options)
    if mngr.latest_step() is not None:
        if not resume:
            mngr.close()
            raise ValueError(
                f"{out_dir} already holds a checkpoint (step {mngr.latest_step()}); pass --resume or another --out"
            )
        abstract = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype, sharding=replicated),
            {"params": params, "opt_state": opt_state},
        )
        step, meta, restored = _restore_intact(mngr, out_dir, abstract, model_config, config, say)
        params, opt_state = restored["params"], restored["opt_state"]
        best, bad_evals, record = (
            meta["trainer"]["best"],
            meta["trainer"]["bad_evals"],
            meta["trainer"]["record"],
        )
        t_start -= meta["trainer"]["elapsed_s"]
    state = TrainState(
        jax.device_put(params, replicated),
        jax.device_put(opt_state, replicated),
        jnp.asarray(step, jnp.int32),
    )
    state = jax.device_put(state, replicated)

    def save(state: TrainState, step: int):
        params_h, opt_h = host(state.params), host(state.opt_state)
        meta = {
            "format": CHECKPOINT_FORMAT,
            "model_config": json.loads(model_config.to_json()),
            "train_config": config.as_dict(),
            "checksums": {"params": tree_checksum(params_h), "opt_state": tree_checksum(opt_h)},
            "params": count_params(params_h),
            "trainer": {
                "step": step,
                "epoch": step // steps_per_epoch,
                "index_in_epoch": step % steps_per_epoch,
                "best": best,
                "bad_evals": bad_evals,
                "record": record,
                "elapsed_s": time.monotonic() - t_start,
                "total_steps": total_steps,
            },
        }
        mngr.save(
            step,
            args=ocp.args.Composite(
                params=ocp.args.StandardSave(state.params),
                opt_state=ocp.args.StandardSave(state.opt_state),
                meta=ocp.args.JsonSave(meta),
            ),
            force=True,
        )
        mngr.wait_until_finished()

    # --- loop ------------------------------------------------------------------------------------------------
    end = total_steps if max_steps is None else min(total_steps, max_steps)
    if say is not None and is_main:
        if total_steps == steps_per_epoch * config.epochs:
            schedule = f"{total_steps} steps = {config.epochs} epochs x {steps_per_epoch} steps"
        else:
            schedule = f"{total_steps} steps (the config's max_steps; {config.epochs} epochs would be {steps_per_epoch * config.epochs})"
        bounds = [f"{schedule} of {config.batch_size} windows"]
        if max_steps is not None and max_steps < total_steps:
            bounds.append(f"--max-steps {max_steps}")
        if minutes is not None:
            bounds.append(f"--minutes {minutes:g}")
        start = (
            f"from step {step}"
            if step
            else ("from the given weights" if init_params is not None else "from scratch")
        )
        say(f"training {start}; stops at the first of: {'; '.join(bounds)}")
        unused = [r for r in config.augment.rates if not rate_patterns([r], data_fps)]
        if unused:
            say(
                f"--rates {' '.join(f'{r:g}' for r in unused)}: nothing to emulate (at or above the data's "
                f"{data_fps:.3g} fps, the tracker takes every k-th frame)"
            )
        if patterns:
            rates = ", ".join(f"{r:g}" for r in config.augment.rates if rate_patterns([r], data_fps))
            say(
                f"{config.augment.rate_fraction:.0%} of the windows as a {rates} fps camera gives them to "
                f"the tracker (the data: {data_fps:.3g} fps)"
            )
    bar = tqdm(
        total=total_steps,
        initial=step,
        disable=not (progress and is_main),
        desc="train",
        unit="step",
        dynamic_ncols=True,
    )
    stopped = "finished" if end == total_steps else "max steps"
    base_key = jax.random.key(config.seed)
    losses, t_window, n_window = [], time.monotonic(), 0
    while step < end:
        batch = device_batch(step)
        (feats, vis, imu, imu_valid), (labels, label_valid, dt), interval = _augmented_features(
            config.augment, patterns, model_config.rate_input, jax.random.fold_in(base_key, step), batch
        )
        state, terms = _train_step(
            model_config,
            config,
            total_steps,
            state,
            feats,
            vis,
            labels,
            label_valid,
            dt,
            imu,
            imu_valid,
            interval if model_config.rate_input else None,
        )
        step += 1
        losses.append(terms)
        n_window += config.batch_size
        bar.update(1)
        out_of_time = minutes is not None and time.monotonic() - t_start > 60.0 * minutes
        if interrupted.is_set() and not (step % config.eval_every == 0 or step == end or out_of_time):
            # Ctrl-C between validation passes: a checkpoint now, without an extra validation pass (it
            # would change the early-stopping state, so a resumed run would differ from an uninterrupted one)
            record = {
                **record,
                "step": step,
                "epoch": step / steps_per_epoch,
                "elapsed_s": time.monotonic() - t_start,
            }
            save(state, step)
            stopped = "interrupted"
            break
        if step % config.eval_every == 0 or step == end or out_of_time:
            train_terms = jax.tree_util.tree_map(lambda *x: float(np.mean(host(jnp.stack(x)))), *losses)
            rate = n_window / max(time.monotonic() - t_window, 1e-9)
            val = (
                evaluate_windows(
                    model_config, host(state.params), val_frames, val_starts, 256, config.turn_weight
                )
                if len(val_starts)
                else {}
            )
            record = {
                "step": step,
                "epoch": step / steps_per_epoch,
                "train_loss": train_terms.total,
                "train_velocity_loss": train_terms.velocity,
                "train_turn_loss": train_terms.turn,
                "train_drift_loss": train_terms.drift,
                **val,
                "samples_per_s": rate,
                "elapsed_s": time.monotonic() - t_start,
            }
            score = val.get("val_loss", train_terms.total)
            if score < best:
                best, bad_evals = score, 0
            else:
                bad_evals += 1
            if log is not None and is_main:
                log(record)
            bar.set_postfix(
                loss=f"{train_terms.total:.4f}",
                val=f"{val.get('val_loss', math.nan):.4f}",
                speed_mae=f"{val.get('val_speed_mae_mps', math.nan):.3f}",
                sps=f"{rate:.0f}",
            )
            save(state, step)
            losses, t_window, n_window = [], time.monotonic(), 0
            if config.patience and bad_evals >= config.patience:
                stopped = "early stopping"
                break
            if out_of_time:
                stopped = "time budget"
                break
        if interrupted.is_set():
            stopped = "interrupted"
            break
    bar.close()
    if mngr.latest_step() != step:
        save(state, step)
    mngr.close()
    return {**record, "stopped": stopped, "total_steps": total_steps}


def plot_learning_curves(log_path: str | os.PathLike, png_path: str | os.PathLike) -> None:
    """Plot the JSON-lines log of `train` (losses and validation speed error over steps), atomically.

    The figure is drawn on its own Agg canvas, outside pyplot, so the caller's backend stays as it is.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    records = {}
    for line in pathlib.Path(log_path).read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            records[r["step"]] = r  # a resumed run logs some steps again; keep the last
    steps = sorted(records)
    fig = Figure(figsize=(10, 3.5))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    for key in ("train_loss", "val_loss", "train_drift_loss"):
        ys = [records[s].get(key) for s in steps]
        if any(y is not None and y > 0 for y in ys):
            ax1.plot(steps, [np.nan if y is None else y for y in ys], label=key)
    ax1.set_yscale("log")
    ax1.set_xlabel("step")
    ax1.set_title("loss (normalised units)")
    ax1.legend()
    for key, label in (
        ("val_speed_mae_mps", "speed MAE (m/s)"),
        ("val_angular_mae_radps", "angular MAE (rad/s)"),
    ):
        ys = [records[s].get(key, np.nan) for s in steps]
        ax2.plot(steps, ys, label=label)
    ax2.axhline(0.0288, color="grey", ls="--", lw=0.8, label="paper speed MAE")
    ax2.set_xlabel("step")
    ax2.set_title("validation")
    ax2.legend()
    fig.tight_layout()
    png_path = pathlib.Path(png_path)
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, dpi=100)
