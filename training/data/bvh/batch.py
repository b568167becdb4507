"""BVH files into session files: one clip (`session_from_bvh`) and a batch with its report (`import_files`).

`session_from_bvh` reads a file, turns it into a `BvhMotion` (`training.data.bvh.motion`) and puts the
simulator's waist camera, shoe markers and noise model on it through `training.data.session.build_session`,
the same path simulated sessions take. Every random draw of a clip comes from `clip_seed(seed, file name)`,
so a clip's session does not depend on the order of the batch. `import_files` writes one
`<file stem>.npz` per clip, skips and reports the files that fail (`ImportReport`), and can spread the
work over processes. This module does the file I/O of the import; the command is `llt import-bvh`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import pathlib
import re
import zlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from kinematics import read_bvh
from llt_jax.camera import CAMERA_FPS
from training.data.bvh.motion import BvhMotion, motion_from_clip
from training.sim.imu import ImuConfig


def clip_seed(seed: int, name: str) -> np.random.Generator:
    """The random stream of one clip: from the run's seed and the file name, so order does not matter."""
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8"))])


def session_from_bvh(
    path: str | pathlib.Path,
    fps: float = CAMERA_FPS,
    seed: int = 0,
    joints: Mapping[str, str] | None = None,
    units: str = "auto",
    up: str = "auto",
    smoothing_window: int = 0,
    noise=None,
    rig=None,
    mirror: bool = False,
    augment: int = 0,
    imu: ImuConfig | None = ImuConfig(),  # noqa: B008 (frozen: one shared default is fine)
    standing_start: float = 0.0,
) -> tuple[dict[str, np.ndarray], BvhMotion]:
    """Read one BVH file and build its session (the simulator's camera, shoe markers and noise model).

    The rig (`sample_rig`) and the shoe template (`shoe_template`, sized from the skeleton) are drawn from
    `clip_seed(seed, file name)`; pass `rig` to fix the camera. With `mirror`, the clip's mirror image
    (`training.data.mirror`: left and right swapped, labels exact) with its own draw of rig and markers.
    With `augment` = i > 0, the i-th time-warped and body-scaled copy (`training.data.warp.draw_warp`, drawn
    from the clip's cadence; labels exact), again with its own draws; `source` records the factors.
    `imu`: the simulated IMU (`training.sim.imu.ImuConfig`; None for none).
    `standing_start`: seconds of standing prepended to the clip (its first pose held, segment "stand", the
    IMU at rest): the still start a wearer makes, in which the tracker estimates the gyro's bias.
    Returns the session dict (validated, format 2; `training.data.session.save_session` writes it) and the
    motion.
    """
    from llt_jax.markers import shoe_template
    from training.data.session import build_session, validate_session
    from training.sim.observe import sample_rig

    path = pathlib.Path(path)
    clip = read_bvh(path)
    motion = motion_from_clip(clip, fps=fps, joints=joints, units=units, up=up)
    name = path.name + ("/mirrored" if mirror else "") + (f"/augment{augment}" if augment else "")
    rng = clip_seed(seed, name)
    if augment:
        from training.data import warp

        time_warp, body_scale = warp.draw_warp(rng, warp.cadence(motion))
        motion = motion_from_clip(
            warp.time_warp_clip(clip, time_warp), fps=fps, joints=joints, units=units, up=up
        )
        motion = warp.scale_motion(motion, body_scale)
        motion = dataclasses.replace(motion, source={**motion.source, "time_warp": time_warp})
    if mirror:
        from training.data.mirror import mirror_motion

        motion = mirror_motion(motion)
    rest_until = None
    if standing_start > 0:
        from training.data.session import with_standing_start

        motion, rest_until = with_standing_start(motion, standing_start)
    rig = sample_rig(rng) if rig is None else rig
    template = shoe_template(motion.subject["foot_length"], motion.subject["ankle_height"], rng=rng)
    source = dict(motion.source)
    source["seed"] = int(seed)
    source["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    session = build_session(
        motion,
        rig,
        template,
        rng,
        smoothing_window=smoothing_window,
        source=source,
        noise=noise,
        imu=imu,
        rest_until=rest_until,
    )
    session["toes_world"] = motion.toes_world.astype(np.float32)
    validate_session(session, name=str(path))
    return session, motion


# ------------------------------------------------------------------------------------------ batches


@dataclasses.dataclass
class ImportReport:
    """What a batch import did: one entry per imported clip, and the skipped files with the reason."""

    imported: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    skipped: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> dict[str, Any]:
        from training.data.session import SEGMENT_NAMES

        per_class = {name: 0.0 for name in SEGMENT_NAMES}
        vis = np.zeros(2)
        frames = 0
        for clip in self.imported:
            for name, minutes in clip["minutes_per_segment"].items():
                per_class[name] += minutes
            vis += np.asarray(clip["foot_visible_fraction"]) * clip["frames"]
            frames += clip["frames"]
        return {
            "clips": len(self.imported),
            "frames": frames,
            "minutes": sum(c["minutes"] for c in self.imported),
            "minutes_per_class": per_class,
            "foot_visible_fraction": (vis / max(frames, 1)).tolist(),
            "skipped": [{"file": f, "reason": r} for f, r in self.skipped],
            "seconds": self.seconds,
        }

    def format(self) -> str:
        s = self.summary()
        lines = [
            f"imported {s['clips']} clip(s), {s['frames']} frames, {s['minutes']:.2f} min in {s['seconds']:.1f} s",
            "minutes per class: " + ", ".join(f"{k} {v:.2f}" for k, v in s["minutes_per_class"].items()),
            "frames with a foot fit (>= 2 markers seen): left {:.0%}, right {:.0%}".format(
                *s["foot_visible_fraction"]
            ),
        ]
        if self.skipped:
            lines.append(f"skipped {len(self.skipped)} file(s):")
            lines += [f"  {f}: {r}" for f, r in self.skipped]
        return "\n".join(lines)


def collect_bvh_files(inputs: Sequence[str | pathlib.Path]) -> list[pathlib.Path]:
    """The BVH files named by `inputs`: files as given, folders searched recursively for *.bvh (sorted).

    Raises FileNotFoundError for an input that does not exist.
    """
    files: list[pathlib.Path] = []
    for item in inputs:
        path = pathlib.Path(item)
        if path.is_dir():
            files += sorted(p for p in path.rglob("*") if p.suffix.lower() == ".bvh" and p.is_file())
        elif path.exists():
            files.append(path)
        else:
            raise FileNotFoundError(f"{path}: no such file or folder")
    seen: set[pathlib.Path] = set()
    unique = []
    for f in files:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique


def _output_name(path: pathlib.Path, taken: set[str]) -> str:
    name = path.stem
    if name in taken:
        name = f"{path.stem}-{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]}"
    taken.add(name)
    return name + ".npz"


def _import_one(job: tuple[str, str, dict[str, Any]]) -> tuple[str, dict[str, Any] | None, str | None]:
    """Import one file (runs in a worker process too). Returns (file, clip info, None) or (file, None, why)."""
    from training.data.session import save_session, session_stats

    src, out, options = job
    try:
        session, _ = session_from_bvh(src, **options)
        save_session(out, session)
    except Exception as err:  # one bad file must not stop the batch: report it and go on
        reason = str(err) if isinstance(err, ValueError | OSError) else f"{type(err).__name__}: {err}"
        # The summary names the file already: "f.bvh:155: truncated ..." -> "line 155: truncated ...".
        if reason.startswith(src):
            reason = re.sub(r"^:(\d+):", r"line \1:", reason[len(src) :]).lstrip(": ")
        return src, None, reason
    stats = session_stats(session)
    visible = (np.asarray(session["marker_visible"]).sum(-1) >= 2).mean(0)
    info = {
        "file": src,
        "session": out,
        "frames": stats["frames"],
        "minutes": stats["minutes"],
        "minutes_per_segment": stats["minutes_per_segment"],
        "foot_visible_fraction": visible.tolist(),
    }
    return src, info, None


def import_files(
    files: Sequence[str | pathlib.Path],
    out_dir: str | pathlib.Path,
    fps: float = CAMERA_FPS,
    seed: int = 0,
    joints: Mapping[str, str] | None = None,
    units: str = "auto",
    up: str = "auto",
    smoothing_window: int = 0,
    workers: int = 1,
    progress: bool = True,
    mirror: bool = False,
    augment: int = 0,
    imu: bool = True,
    standing_start: float = 0.0,
) -> ImportReport:
    """Import BVH files into session files `out_dir/<file stem>.npz`; bad files are reported and skipped.

    With `mirror`, each clip's mirror image is written too (`<file stem>_mirrored.npz`). With `augment` = N,
    N time-warped, body-scaled copies of each (`<file stem>[_mirrored]_aug<i>.npz`, i = 1..N). `imu`:
    simulated IMU samples in every session (`training.sim.imu`); `standing_start`: seconds of standing
    before each clip (`session_from_bvh`). `workers` > 1 imports in that many processes (spawned; each imports JAX and compiles the label
    function once, so it pays off only for large batches on idle cores). Progress is a tqdm bar on
    stderr when `progress`.
    """
    import time

    from tqdm import tqdm

    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    options = {
        "fps": fps,
        "seed": seed,
        "joints": dict(joints) if joints else None,
        "units": units,
        "up": up,
        "smoothing_window": smoothing_window,
        "standing_start": float(standing_start),
        **({} if imu else {"imu": None}),
    }
    taken: set[str] = set()
    jobs = [(str(f), str(out_dir / _output_name(pathlib.Path(f), taken)), options) for f in files]
    if mirror:
        mirrored = {**options, "mirror": True}
        jobs += [(src, out[: -len(".npz")] + "_mirrored.npz", mirrored) for src, out, _ in list(jobs)]
    if augment > 0:
        jobs += [
            (src, out[: -len(".npz")] + f"_aug{i}.npz", {**opts, "augment": i})
            for src, out, opts in list(jobs)
            for i in range(1, augment + 1)
        ]
    report = ImportReport()
    start = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="import-bvh", unit="clip", disable=not progress)
    results = []
    if workers > 1 and len(jobs) > 1:
        import concurrent.futures
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            for result in pool.map(_import_one, jobs, chunksize=4):
                results.append(result)
                bar.update()
    else:
        for job in jobs:
            results.append(_import_one(job))
            bar.update()
    bar.close()
    for src, info, reason in results:
        if info is None:
            report.skipped.append((src, reason or "unknown error"))
        else:
            report.imported.append(info)
    report.seconds = time.perf_counter() - start
    return report
