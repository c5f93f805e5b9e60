"""One simulated run, end to end: world -> true motion -> sensors -> bag and side files.

`run_simulation(config, out_dir)` writes into `out_dir`:

    run.bag | run.mcap   the rig's topics (tools.sim.config.TOPICS), in bag-time order
    truth.tum            noise-free base_link in map at the IMU rate (200 Hz)
    world.yaml, boat.yaml, camera.yaml (scaled to the rendered resolution)
    flips.csv            (--alvar) every wrong (flipped) alvar report
    overhead.mp4, overhead.csv   (--overhead) the drone video and its per-frame pose
    overhead_camera.yaml (--overhead) the drone camera (with its rolling-shutter readout)
    sim.json             the config and the summary

Every random draw comes from `SeedSequence(seed)` split per subsystem; rendering in
worker processes keeps frame order, so a seed always gives the same bytes.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from control.boat import BoatConfig, load_boat
from planning.world import WorldConfig, default_dataset_dir, load_world
from slam.trajectory import Trajectory, write_tum
from tags.camera import CameraModel
from tags.camera_yaml import load_camera_info, save_camera_info
from tags.types import CameraInfo, FloatArray, GpsFix, ImuSample, Pose3, TruthPose
from tags.yamlio import atomic_write_text
from tools.bags import BagWriter
from tools.errors import ToolError
from tools.sim.alvar import (
    AlvarMode,
    AlvarReport,
    FlipSource,
    simulate_alvar,
    write_flips_csv,
)
from tools.sim.alvar_pnp import simulate_alvar_pnp
from tools.sim.config import TOPICS, SimConfig, SimSummary, Subsystem, subsystem_rngs
from tools.sim.flip_regions import FlipRegion, make_bundle_flip_regions, make_flip_regions
from tools.sim.motion import BodyMotion, MotionModel, make_bobbing
from tools.sim.overhead import drone_views, markers_visible, render_overhead
from tools.sim.overhead_files import write_overhead_sidecars, write_overhead_video
from tools.sim.sensors import drone_truth, gps_fixes, imu_samples, simulate_imu_errors
from tools.sim.world import PlanarRun, simulate_world

__all__ = ["FRAME_IDS", "LATENCY_NS", "run_simulation", "sample_stamps_ns"]

FRAME_IDS = {"map": "map", "base": "base_link", "camera": "csi_cam_0_optical",
             "imu": "imu_link", "gps": "gps"}
"""Frame ids written in headers and /tf_static."""

LATENCY_NS = {"image": 35_000_000, "camera_info": 35_000_000, "imu": 2_000_000,
              "gps": 80_000_000, "truth": 0, "alvar": 120_000_000}
"""Receive latency of each stream (bag time minus stamp), ns: transport and, for
ar_track_alvar, processing. The drone truth is merged offline at its stamp."""


def sample_stamps_ns(rate_hz: float, duration_s: float) -> np.ndarray:
    """Return relative stamps k / rate (ns, int64) for k / rate <= duration."""
    count = math.floor(duration_s * rate_hz + 1e-9) + 1
    return np.round(np.arange(count) * (1e9 / rate_hz)).astype(np.int64)


def _pose_of(motion: BodyMotion, index: int) -> Pose3:
    return gtsam.Pose3(gtsam.Rot3(motion.R_map_base[index]), motion.position_map_m[index])


def _quats_xyzw(R: FloatArray) -> FloatArray:
    q: FloatArray = Rotation.from_matrix(R).as_quat()
    out: FloatArray = np.where(q[:, 3:4] < 0, -q, q)
    return out


# -- rendering in worker processes -------------------------------------------------------

_WORKER: dict[str, Any] = {}


def _init_renderer(dataset_dir: str, info: CameraInfo, T_base_cam_matrix: FloatArray,
                   seed: int, quality: int) -> None:
    """Build this process's renderer (each worker owns one; they share nothing).

    A failure is kept and raised by the first render: an initializer that raises makes
    multiprocessing respawn the worker forever.
    """
    _WORKER.clear()
    _WORKER["quality"] = quality
    try:
        from tools.sim.render import Renderer

        world = load_world(Path(dataset_dir) / "world.yaml")
        _WORKER["renderer"] = Renderer(world, CameraModel(info),
                                       gtsam.Pose3(T_base_cam_matrix), seed)
    except Exception as exc:  # re-raised, chained, in _render_jpeg
        _WORKER["error"] = exc


def _render_jpeg(job: tuple[FloatArray, int, float]) -> bytes:
    """Render and JPEG-encode one frame: (T_map_base 4x4, stamp_ns, yaw rate rad/s)."""
    from tools.sim.photometric import encode_jpeg

    if "error" in _WORKER:
        error = _WORKER["error"]
        raise ToolError(f"the renderer could not be built: {error}") from error
    matrix, stamp_ns, yaw_rate = job
    image = _WORKER["renderer"].render(gtsam.Pose3(matrix), int(stamp_ns),
                                       yaw_rate_radps=float(yaw_rate))
    return bytes(encode_jpeg(image, int(_WORKER["quality"])))


def _render_frames(jobs: list[tuple[FloatArray, int, float]], init_args: tuple[Any, ...],
                   workers: int, bar: Callable[[Iterator[bytes]], Iterator[bytes]]
                   ) -> list[bytes]:
    """Render every frame in order, in `workers` processes (1: here)."""
    if workers <= 1 or len(jobs) < 8:
        _init_renderer(*init_args)
        return list(bar(_render_jpeg(job) for job in jobs))
    # spawn: the children must not inherit open3d's or BLAS's threads mid-flight.
    context = multiprocessing.get_context("spawn")
    with context.Pool(workers, initializer=_init_renderer, initargs=init_args) as pool:
        return list(bar(pool.imap(_render_jpeg, jobs, chunksize=4)))


# -- the run ----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Inputs:
    dataset_dir: Path
    world: WorldConfig
    boat: BoatConfig
    camera: CameraModel


def _load_inputs(config: SimConfig) -> _Inputs:
    dataset_dir = Path(config.dataset_dir) if config.dataset_dir else default_dataset_dir()
    world = load_world(dataset_dir / "world.yaml")
    boat = load_boat(dataset_dir / "boat.yaml")
    width, height = config.resolution
    camera = CameraModel(load_camera_info(dataset_dir / "camera.yaml")).scaled(width, height)
    # The rig's optical frame name, whatever camera_name the calibration file carries.
    camera = CameraModel(dataclasses.replace(camera.info, frame_id=FRAME_IDS["camera"]))
    return _Inputs(dataset_dir, world, boat, camera)


# The planar simulation is most of a no-image run's cost and does not depend on the
# sensor settings, so runs of one seed with different alvar settings (the flip benchmark)
# share it. Keyed on everything else; the generators it uses (current, motor, start,
# thrust noise) serve nothing after it, so a cached result matches a fresh one exactly.
_PLANAR_CACHE: dict[tuple[SimConfig, str], PlanarRun] = {}
_PLANAR_CACHE_SIZE = 2


def _planar_run(config: SimConfig, inputs: _Inputs,
                rngs: dict[Subsystem, np.random.Generator]) -> PlanarRun:
    """Return `simulate_world` for the config, reusing the last runs' when they match."""
    key = (dataclasses.replace(config, alvar=False, alvar_mode=AlvarMode.INDEPENDENT,
                               alvar_flips=FlipSource.MIRROR, images=False, overhead=False,
                               progress=False, workers=1), str(inputs.dataset_dir))
    planar = _PLANAR_CACHE.get(key)
    if planar is None:
        planar = simulate_world(config, inputs.boat, inputs.world, rngs)
        while len(_PLANAR_CACHE) >= _PLANAR_CACHE_SIZE:
            del _PLANAR_CACHE[next(iter(_PLANAR_CACHE))]
        _PLANAR_CACHE[key] = planar
    return planar


def run_simulation(config: SimConfig, out_dir: str | Path,
                   write_until_s: float | None = None) -> SimSummary:
    """Simulate one run and write its bag and side files into `out_dir`.

    Args:
        config: the run's settings.
        out_dir: output folder (created; existing run files are replaced).
        write_until_s: write only messages stamped before this time from the start, s
            (the whole run is still simulated, so they are identical to a full run's).

    Returns:
        What was written and measured.

    Raises:
        ToolError: bad scenario start, or the output cannot be written.
        ConfigError: the dataset files are invalid.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    inputs = _load_inputs(config)
    world, camera = inputs.world, inputs.camera
    rig = inputs.boat.rig
    rngs = subsystem_rngs(config.seed)
    wall: dict[str, float] = {}
    limit_ns = None if write_until_s is None else round(write_until_s * 1e9)

    def keep(stamps: np.ndarray) -> np.ndarray:
        return stamps if limit_ns is None else stamps[stamps < limit_ns]

    clock = time.perf_counter()
    planar = _planar_run(config, inputs, rngs)
    result = planar.result
    model = MotionModel(result.t_s, result.x_m, result.y_m, result.psi_rad,
                        make_bobbing(config.waves, rngs[Subsystem.WAVES]))
    duration = min(config.duration_s, float(result.t_s[-1]))
    wall["simulate"] = time.perf_counter() - clock

    clock = time.perf_counter()
    t0 = config.start_stamp_ns
    # Noise is drawn for the full run, then cut, so a truncated run matches a full one.
    imu_rel = sample_stamps_ns(config.imu_rate_hz, duration)
    imu_motion = model.evaluate(imu_rel * 1e-9)
    errors = simulate_imu_errors(len(imu_rel), config.imu_rate_hz, rig.imu,
                                 config.imu_turn_on, rngs[Subsystem.IMU])
    imu = imu_samples(imu_rel + t0, imu_motion, rig.T_base_imu, errors)
    gps_rel = sample_stamps_ns(config.gps_rate_hz, duration)
    gps_motion = model.evaluate(gps_rel * 1e-9)
    fixes, _ = gps_fixes(gps_rel + t0, gps_motion.position_map_m, world.origin,
                         config.gps_noise, rngs[Subsystem.GPS])
    truth_rel = sample_stamps_ns(config.truth_rate_hz, duration)
    truth, _ = drone_truth(truth_rel + t0, model.evaluate(truth_rel * 1e-9),
                           config.drone_noise, rngs[Subsystem.DRONE])
    frame_rel = sample_stamps_ns(config.fps, duration)
    frame_motion = model.evaluate(frame_rel * 1e-9)
    flips_path = out / "flips.csv"
    alvar_reports: list[AlvarReport] = []
    flip_count = 0
    if config.alvar:
        # Regions are drawn for both sources so the other streams' draws never depend on it.
        make_regions = (make_bundle_flip_regions if config.alvar_mode is AlvarMode.BUNDLE
                        else make_flip_regions)
        regions: tuple[FlipRegion, ...] = make_regions(world, rngs[Subsystem.FLIP_REGIONS])
        fps_multiple = abs(config.fps / config.alvar_rate_hz - round(config.fps
                                                                      / config.alvar_rate_hz))
        # ar_track_alvar ran on camera frames: reuse their stamps when the rates divide.
        if fps_multiple < 1e-9:
            step = round(config.fps / config.alvar_rate_hz)
            alvar_rel = frame_rel[::step]
        else:
            alvar_rel = sample_stamps_ns(config.alvar_rate_hz, duration)
        alvar_motion = model.evaluate(alvar_rel * 1e-9)
        T_map_cams = [_pose_of(alvar_motion, i).compose(rig.T_base_cam)
                      for i in range(len(alvar_rel))]
        if config.alvar_flips is FlipSource.PNP:
            regions = ()
            alvar_reports, events = simulate_alvar_pnp(
                list(alvar_rel + t0), T_map_cams, list(alvar_motion.omega_base_radps[:, 2]),
                world, camera, config.alvar_noise, rngs[Subsystem.ALVAR],
                mode=config.alvar_mode)
        else:
            alvar_reports, events = simulate_alvar(list(alvar_rel + t0), T_map_cams, world,
                                                   camera, regions, config.alvar_noise,
                                                   rngs[Subsystem.ALVAR],
                                                   mode=config.alvar_mode)
        if limit_ns is not None:
            events = [e for e in events if e.stamp_ns - t0 < limit_ns]
        flip_count = len(events)
        write_flips_csv(str(flips_path), events, regions, config.alvar_mode,
                        config.alvar_flips)
    wall["sensors"] = time.perf_counter() - clock

    # Truth beside the bag: noise-free base_link at the IMU rate.
    files: dict[str, Path] = {}
    tum_rel = keep(imu_rel)
    trajectory = Trajectory(tum_rel + t0, imu_motion.position_map_m[:len(tum_rel)],
                            _quats_xyzw(imu_motion.R_map_base[:len(tum_rel)]))
    files["truth"] = out / "truth.tum"
    write_tum(files["truth"], trajectory, header=(
        f"berth sim {config.scenario.value} seed {config.seed}: noise-free base_link in map"))

    frames: list[bytes] = []
    frame_keep = keep(frame_rel)
    render_fps = math.nan
    clock = time.perf_counter()
    if config.images and len(frame_keep):
        seed = int(rngs[Subsystem.RENDER].integers(0, 2**31 - 1))
        # The renderer takes time from the start of the run (its exposure schedule).
        jobs = [(np.asarray(_pose_of(frame_motion, i).matrix()), int(frame_keep[i]),
                 float(frame_motion.omega_base_radps[i, 2])) for i in range(len(frame_keep))]
        init_args = (str(inputs.dataset_dir), camera.info,
                     np.asarray(rig.T_base_cam.matrix()), seed, config.jpeg_quality)

        def bar(items: Iterator[bytes]) -> Iterator[bytes]:
            return iter(tqdm(items, total=len(jobs), desc="render", unit="frame",
                             disable=not config.progress, leave=False))

        frames = _render_frames(jobs, init_args, config.workers, bar)
        render_fps = len(frames) / max(1e-9, time.perf_counter() - clock)
    wall["render"] = time.perf_counter() - clock

    clock = time.perf_counter()
    if config.overhead:
        settings = config.overhead_settings
        over_rel = keep(sample_stamps_ns(settings.fps, duration))
        # Poses over each frame's readout (one, at the frame's time, for a global shutter):
        # a rolling-shutter frame draws the boat row band by row band between them.
        readout_s = np.linspace(0.0, settings.readout_s, 7 if settings.readout_s > 0 else 1)
        over_motion = model.evaluate((over_rel[:, None] * 1e-9 + readout_s[None]).reshape(-1))
        over_poses = np.column_stack([over_motion.position_map_m[:, :2],
                                      over_motion.euler_rpy_rad[:, 2]]).reshape(
                                          len(over_rel), len(readout_s), 3)
        views = drone_views(over_rel + t0, world, settings, rngs[Subsystem.OVERHEAD])
        index = {view.stamp_ns: i for i, view in enumerate(views)}
        noise_rng = rngs[Subsystem.OVERHEAD_NOISE]
        boat = inputs.boat

        def frame_for(view: Any) -> Any:
            poses = over_poses[index[view.stamp_ns]]
            return render_overhead(view, world, poses if len(poses) > 1 else poses[0],
                                   boat.length_m, boat.beam_m, settings, noise_rng)

        def visible_for(view: Any) -> bool:
            return markers_visible(view, world, over_poses[index[view.stamp_ns], 0],
                                   boat.length_m, boat.beam_m, settings)

        files["overhead"] = out / "overhead.mp4"
        files["overhead_csv"] = out / "overhead.csv"
        write_overhead_video(files["overhead"], files["overhead_csv"],
                             list(tqdm(views, desc="overhead", unit="frame",
                                       disable=not config.progress, leave=False)),
                             frame_for, settings, visible_for)
    wall["overhead"] = time.perf_counter() - clock

    clock = time.perf_counter()
    bag_path = out / config.bag_name
    counts = _write_bag(bag_path, config, camera.info, rig.T_base_cam, rig.T_base_imu, imu,
                        fixes, truth, frame_rel[:len(frame_keep)] + t0, frames,
                        alvar_reports, limit_ns, t0)
    wall["write"] = time.perf_counter() - clock

    files["bag"] = bag_path
    for name in ("world.yaml", "boat.yaml"):
        target = out / name
        if Path(inputs.dataset_dir / name).resolve() != target.resolve():
            shutil.copyfile(inputs.dataset_dir / name, target)
        files[name.split(".")[0]] = target
    files["camera"] = out / "camera.yaml"
    save_camera_info(files["camera"], camera.info)
    if config.overhead:
        files["overhead_camera"] = out / "overhead_camera.yaml"
        copied = Path(inputs.dataset_dir / "boat.yaml").resolve() != files["boat"].resolve()
        # The dataset's own boat.yaml is never rewritten (a run written into its folder).
        world_copied = (Path(inputs.dataset_dir / "world.yaml").resolve()
                        != files["world"].resolve())
        write_overhead_sidecars(files["overhead_camera"], files["boat"] if copied else None,
                                config.overhead_settings,
                                files["world"] if world_copied else None)
    if config.alvar:
        files["flips"] = flips_path
    files["summary"] = out / "sim.json"
    summary = SimSummary(
        out_dir=out, bag_path=bag_path, files=files,
        start_xy_heading=planar.start_xy_heading, gains=planar.gains,
        current_mps=planar.current_mps, docked=bool(result.docked),
        docked_at_s=float(result.docked_at_s),
        cross_track_rmse_m=float(np.sqrt(np.mean(result.cross_track_m**2))),
        max_yaw_rate_radps=float(np.max(np.abs(result.r_radps))),
        counts=counts, flips=flip_count, bag_bytes=_size_of(bag_path), wall_s=wall,
        render_fps=render_fps)
    recorded = summary.to_dict()
    del recorded["out_dir"]  # machine-specific; the file sits in it
    atomic_write_text(files["summary"], json.dumps(
        {"config": config.to_dict(), "summary": recorded}, indent=2) + "\n")
    return summary


def _size_of(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _write_entry(bag: BagWriter, kind: str, payload: Any, info: CameraInfo, bag_time_ns: int
                 ) -> None:
    """Write one message of a stream (the payload is that stream's record)."""
    ids = FRAME_IDS
    if kind == "imu":
        bag.write_imu(TOPICS["imu"], payload, ids["imu"], bag_time_ns=bag_time_ns)
    elif kind == "gps":
        bag.write_navsatfix(TOPICS["gps"], payload, ids["gps"], bag_time_ns=bag_time_ns)
    elif kind == "truth":
        bag.write_pose_stamped(TOPICS["truth"], payload.stamp_ns, payload.T_map_base,
                               ids["map"], bag_time_ns=bag_time_ns)
    elif kind == "camera_info":
        bag.write_camera_info(TOPICS["camera_info"], payload, info, bag_time_ns=bag_time_ns)
    elif kind == "image":
        stamp_ns, data = payload
        bag.write_image_compressed(TOPICS["image"], stamp_ns, data, info.frame_id,
                                   bag_time_ns=bag_time_ns)
    else:
        bag.write_alvar_markers(TOPICS["alvar"], payload.stamp_ns, list(payload.detections),
                                info.frame_id, bag_time_ns=bag_time_ns)


_STREAM_ORDER = {"imu": 0, "gps": 1, "truth": 2, "camera_info": 3, "image": 4, "alvar": 5}


def _write_bag(path: Path, config: SimConfig, info: CameraInfo, T_base_cam: Pose3,
               T_base_imu: Pose3, imu: list[ImuSample], fixes: list[GpsFix],
               truth: list[TruthPose], frame_stamps_ns: np.ndarray, frames: list[bytes],
               alvar: list[AlvarReport], limit_ns: int | None, t0: int) -> dict[str, int]:
    """Write every message in bag-time order (stamp + stream latency); count per topic."""
    # (bag time, stream order, kind, payload): sorting gives a recorder's order.
    entries: list[tuple[int, int, str, Any]] = []

    def add(stamp_ns: int, kind: str, payload: Any) -> None:
        if limit_ns is None or stamp_ns - t0 < limit_ns:
            entries.append((stamp_ns + LATENCY_NS[kind], _STREAM_ORDER[kind], kind, payload))

    for sample in imu:
        add(sample.stamp_ns, "imu", sample)
    for fix in fixes:
        add(fix.stamp_ns, "gps", fix)
    for pose in truth:
        add(pose.stamp_ns, "truth", pose)
    for i, stamp in enumerate(int(s) for s in frame_stamps_ns):
        add(stamp, "camera_info", stamp)
        if i < len(frames):
            add(stamp, "image", (stamp, frames[i]))
    for report in alvar:
        add(report.stamp_ns, "alvar", report)
    entries.sort(key=lambda e: (e[0], e[1]))
    counts: dict[str, int] = {TOPICS["tf_static"]: 1}
    try:
        with BagWriter(path, bag_format=config.bag_format, overwrite=True) as bag:
            bag.write_tf_static([(FRAME_IDS["base"], info.frame_id, T_base_cam),
                                 (FRAME_IDS["base"], FRAME_IDS["imu"], T_base_imu)])
            for bag_time, _, kind, payload in tqdm(entries, desc="bag", unit="msg",
                                                   disable=not config.progress, leave=False):
                _write_entry(bag, kind, payload, info, bag_time)
                topic = TOPICS[kind]
                counts[topic] = counts.get(topic, 0) + 1
    except OSError as exc:
        raise ToolError(f"{path}: cannot write the bag ({exc})") from exc
    return counts
