"""``make bench``: speed of the simulator's parts, measured in one run (ratios, not absolutes).

Measured on one core (Open3D casts with one thread, PyBullet's ``rayTestBatch`` with one),
and ray casting also with every core for each backend. The
machine is noisy, so each figure is the median of several repeats and comparisons are made
between numbers of the same run.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

THESIS_GAZEBO_STEPS_PER_S = 14.0


def _median_time_s(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _raycast_scene(world: Any, poses: list[Any], repeats: int, threads: int) -> dict[str, Any]:
    """Both backends on one scene, timed in alternation — Open3D, PyBullet, Open3D, … — so that
    the machine's load swings hit both alike and their ratio stays meaningful."""
    from rmfcli.sim.lidar import Lidar

    lidars = {b: Lidar("os1-64", b, threads=threads) for b in ("open3d", "pybullet")}
    for lidar in lidars.values():
        lidar.set_world(world)
    directions = lidars["open3d"].directions_body  # an unrotated sensor's rays, {w} = {b}
    times: dict[str, list[float]] = {b: [] for b in lidars}
    for i in range(repeats + 1):
        for name, lidar in lidars.items():
            t0 = time.perf_counter()
            for p in poses:
                lidar.backend.cast(p, directions)
            if i > 0:  # the first round warms both up
                times[name].append((time.perf_counter() - t0) / len(poses))
    rays = lidars["open3d"].profile.rays
    out: dict[str, Any] = {"rays_per_scan": rays, "threads": threads, "backends": {}}
    for name, lidar in lidars.items():
        t = statistics.median(times[name])
        out["backends"][name] = {"ms_per_scan": 1e3 * t, "rays_per_s": rays / t}
        lidar.close()
    o3d, pyb = out["backends"]["open3d"], out["backends"]["pybullet"]
    out["open3d_over_pybullet"] = o3d["rays_per_s"] / pyb["rays_per_s"]
    # The same ratio round by round: its spread says how far the machine's noise moves it.
    ratios = sorted(p / o for o, p in zip(times["open3d"], times["pybullet"], strict=True))
    out["ratio_quartiles"] = [ratios[len(ratios) // 4], ratios[(3 * len(ratios)) // 4]]
    return out


def bench_raycasting(repeats: int = 20) -> dict[str, Any]:
    """Rays/s of both backends on the same scenes and sensor poses: a stage-4 layout (boxes and
    pyramids) and the `field-obstacles` world (boxes and cylinders, which PyBullet finds
    harder); each scene with one ray thread per backend (what each training environment gets)
    and with every core for each backend (what one flight gets)."""
    from rmfcli.sim.stages import STAGES, random_layout, random_spawn_goal
    from rmfcli.sim.world_file import load_world

    rng = np.random.default_rng(0)
    stage4 = random_layout(STAGES[4], rng)
    field = load_world("field-obstacles")
    scenes = {
        "stage 4 layout (seed 0)": (
            stage4,
            [random_spawn_goal(stage4, 6.0, rng)[0] for _ in range(8)],
        ),
        "field-obstacles world": (field, [np.asarray(w) for w in field.waypoints[::3]]),
    }
    out = {
        name: _raycast_scene(w, poses, repeats, threads=1) for name, (w, poses) in scenes.items()
    }
    all_cores = {
        name: _raycast_scene(w, poses, repeats, threads=0) for name, (w, poses) in scenes.items()
    }
    first = next(iter(out.values()))
    # The stage-4 scene on one thread stays the headline numbers (the keys older reports had).
    return {"scene": next(iter(out)), **first, "scenes": out, "scenes_all_cores": all_cores}


def bench_features(repeats: int = 200) -> dict[str, Any]:
    """Time per scan of ``s_pc``: the simulator's range-image path and the generic cloud path."""
    from rmfcli.features import FeatureParams, RangeImageFeatures, pointcloud_features
    from rmfcli.sim.lidar_profiles import get_profile

    params = FeatureParams()
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    dirs = get_profile("os1-64").directions_body()
    ranges = rng.uniform(0.3, 20.0, len(dirs)).astype(np.float32)
    fast = RangeImageFeatures(dirs, params)
    out["range_image_12800_us"] = 1e6 * _median_time_s(lambda: fast(ranges), repeats)
    for profile in ("os1-64", "puck-lite"):
        d = get_profile(profile).directions_body()
        pts = (d * rng.uniform(0.3, 20.0, (len(d), 1))).astype(np.float32)
        out[f"cloud_{len(d)}_us"] = 1e6 * _median_time_s(
            functools.partial(pointcloud_features, pts, params), repeats // 4
        )
    return out


def _fly_actions(env: Any, actions: np.ndarray) -> float:
    """Step ``env`` through ``actions`` (resetting when an episode ends); wall seconds."""
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return time.perf_counter() - t0


def bench_env(steps: int = 600) -> dict[str, Any]:
    """Environment steps/s, stage 4, os1-64, zero action with resets, per backend, and where
    the time of a step goes."""
    from rmfcli.sim.env import RmfEnv
    from rmfcli.sim.sensors import SimulatedLidar

    out: dict[str, Any] = {}
    for backend in ("open3d", "pybullet"):
        env = RmfEnv(stage=4, lidar_backend=backend)
        parts = {"physics": 0.0, "lidar": 0.0, "features": 0.0}
        sensor = env.sensor
        assert isinstance(sensor, SimulatedLidar)
        physics, lidar, features = env._physics, sensor.lidar, sensor.range_features

        def timed(
            name: str, fn: Callable[..., Any], parts: dict[str, float] = parts
        ) -> Callable[..., Any]:
            def wrapper(*args: Any, **kwargs: Any) -> Any:
                t0 = time.perf_counter()
                result = fn(*args, **kwargs)
                parts[name] += time.perf_counter() - t0
                return result

            return wrapper

        # Instance attributes shadow the methods for this benchmark only.
        physics.fly = timed("physics", physics.fly)  # type: ignore[method-assign]
        lidar.scan = timed("lidar", lidar.scan)  # type: ignore[method-assign]
        sensor.range_features = timed("features", features)  # type: ignore[assignment]
        n = steps if backend == "open3d" else max(60, steps // 10)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, (n, 3)).astype(np.float32)
        for key in parts:
            parts[key] = 0.0
        wall = _fly_actions(env, actions)
        env.close()
        share = {k: v / wall for k, v in parts.items()}
        share["rest"] = max(0.0, 1.0 - sum(share.values()))
        out[backend] = {"steps_per_s": n / wall, "ms_per_step": 1e3 * wall / n, "share": share}
    out["thesis_gazebo_steps_per_s"] = THESIS_GAZEBO_STEPS_PER_S
    return out


def bench_confined(steps: int = 600) -> dict[str, Any]:
    """Environment steps/s in a generated tunnel (seed 1, difficulty 0.5) on one core, per
    LiDAR profile, random actions with resets; and the privileged expert's cost a step."""
    from rmfcli.sim.env import RmfEnv
    from rmfcli.sim.generate import generate_world

    t0 = time.perf_counter()
    world = generate_world("tunnel", 1, 0.5)
    out: dict[str, Any] = {
        "world": world.name,
        "generate_s": time.perf_counter() - t0,
        "triangles": int(sum(len(getattr(o, "triangles", ())) for o in world.obstacles)),
    }
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.3, 0.3, (steps, 3)).astype(np.float32)
    for name, kwargs in (
        ("os1-64", {"lidar_profile": "os1-64"}),
        ("os0-64", {"lidar_profile": "os0-64"}),
        ("os1-64, privileged expert", {"lidar_profile": "os1-64", "privileged_expert": True}),
    ):
        t0 = time.perf_counter()
        env = RmfEnv(world=world, **kwargs)
        env.reset(seed=0)
        setup = time.perf_counter() - t0
        wall = _fly_actions(env, actions)
        env.close()
        out[name] = {
            "steps_per_s": steps / wall,
            "ms_per_step": 1e3 * wall / steps,
            "setup_s": setup,
        }
    return out


def bench_training(steps: int = 2000, num_envs: int = 2) -> dict[str, Any]:
    """Training steps/s (environments plus learner) of both presets, stage 1, on both cores:
    ``num_envs`` environment subprocesses and the learner in this process."""
    from dataclasses import replace

    import torch

    from rmfcli.rl.config import preset_config
    from rmfcli.rl.factory import env_config, make_expert, make_model, make_vec_env

    torch.set_num_threads(1)
    out: dict[str, Any] = {"num_envs": num_envs, "steps": steps}
    for preset in ("thesis", "default"):
        cfg = preset_config(preset, "oa", (1,), num_envs=num_envs)
        cfg = replace(cfg, algo=replace(cfg.algo, learning_starts=100))
        env_cfg = env_config(cfg, 1)
        venv = make_vec_env(env_cfg, num_envs, seed=0)
        model = make_model(cfg, env_cfg, venv, make_expert(cfg, env_cfg))
        model.learn(200)  # start-up and the first updates are not what is measured
        t0 = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        wall = time.perf_counter() - t0
        venv.close()
        out[preset] = {
            "steps_per_s": steps / wall,
            "algo": cfg.algo.name,
            "batch_size": cfg.algo.batch_size,
        }
    return out


def run_all(quick: bool = False) -> dict[str, Any]:
    scale = 0.25 if quick else 1.0
    result: dict[str, Any] = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
        },
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "raycasting": bench_raycasting(repeats=max(4, int(20 * scale))),
        "features": bench_features(repeats=max(20, int(200 * scale))),
        "env": bench_env(steps=max(120, int(600 * scale))),
        "confined": bench_confined(steps=max(120, int(600 * scale))),
        "training": bench_training(steps=max(400, int(3000 * scale))),
        "replay": bench_replay(repeats=max(20, int(200 * scale))),
    }
    try:
        from rmfcli.bench_data import run_data_benchmarks
    except ImportError:
        pass
    else:
        result["data"] = run_data_benchmarks()
    from rmfcli.bench_sources import run_sources_benchmarks

    result["sources"] = run_sources_benchmarks(quick)
    from rmfcli.bench_parallel import bench_parallel

    result["parallel"] = bench_parallel(episodes=8 if quick else 30, rounds=1 if quick else 2)
    result["sor-workers"] = measure_section("sor-workers", quick)[0]
    result["closed-loop"] = measure_section("closed-loop", quick)[0]
    result["adversarial"] = measure_section("adversarial", quick)[0]
    return result


# The sections `rmfcli bench --only NAME` measures alone; NAME is also the section's JSON key.
ONLY_SECTIONS = ("parallel", "sor-workers", "closed-loop", "sources", "adversarial")


def measure_section(name: str, quick: bool = False) -> tuple[dict[str, Any], list[str]]:
    """One section of ``ONLY_SECTIONS`` measured alone: its figures, and its Markdown rows."""
    if name == "parallel":
        from rmfcli.bench_parallel import bench_parallel
        from rmfcli.bench_parallel import markdown_rows as parallel_rows

        section = bench_parallel(episodes=8 if quick else 30, rounds=1 if quick else 2)
        return section, parallel_rows(section)
    if name == "sor-workers":
        from rmfcli.bench_sor import bench_sor_workers
        from rmfcli.bench_sor import markdown_rows as sor_rows

        section = bench_sor_workers(rounds=1 if quick else 3)
        return section, sor_rows(section)
    if name == "sources":
        from rmfcli.bench_sources import run_sources_benchmarks

        section = run_sources_benchmarks(quick)
        return section, section["rows"]
    if name == "closed-loop":
        from rmfcli.bench_closed_loop import bench_closed_loop
        from rmfcli.bench_closed_loop import markdown_rows as closed_loop_rows

        section = bench_closed_loop(quick)
        return section, closed_loop_rows(section)
    if name == "adversarial":
        from rmfcli.bench_adversarial import bench_adversarial
        from rmfcli.bench_adversarial import markdown_rows as adversarial_rows

        section = bench_adversarial(episodes=1 if quick else 2, episode_s=10.0 if quick else 30.0)
        return section, adversarial_rows(section)
    raise ValueError(f"no bench section {name!r}; there are {', '.join(ONLY_SECTIONS)}")


def _quartiles(scene: dict[str, Any]) -> str:
    q = scene.get("ratio_quartiles")
    return f" (rounds: ×{q[0]:.1f}–{q[1]:.1f})" if q else ""


def _raycast_rows(rc: dict[str, Any]) -> list[str]:
    rows = []
    for label, scenes in (
        ("one thread each", rc["scenes"]),
        ("every core each", rc.get("scenes_all_cores", {})),
    ):
        for name, sc in scenes.items():
            o3d, pyb = sc["backends"]["open3d"], sc["backends"]["pybullet"]
            rows.append(
                f"| ray casting, {name}, {label}: Open3D (Embree) {o3d['ms_per_scan']:.2f} "
                f"ms/scan ({o3d['rays_per_s'] / 1e6:.1f} M rays/s), PyBullet `rayTestBatch` "
                f"{pyb['ms_per_scan']:.1f} ms/scan ({pyb['rays_per_s'] / 1e6:.2f} M rays/s) | "
                f"×{sc['open3d_over_pybullet']:.1f}{_quartiles(sc)} | ≥ ×20 |"
            )
    return rows


def _confined_rows(cf: dict[str, Any] | None) -> list[str]:
    if not cf:
        return []
    rows = [
        f"| generating {cf['world']} ({cf['triangles']:,} triangles) | {cf['generate_s']:.2f} s | |"
    ]
    for name in ("os1-64", "os0-64", "os1-64, privileged expert"):
        r = cf[name]
        goal = "≥ 300" if name == "os1-64" else ""
        rows.append(
            f"| env steps/s, generated tunnel, {name} | {r['steps_per_s']:.0f} "
            f"({r['ms_per_step']:.2f} ms/step; set-up {r['setup_s']:.2f} s) | {goal} |"
        )
    return rows


def markdown(result: dict[str, Any]) -> str:
    rc, ft, env = result["raycasting"], result["features"], result["env"]
    eo, ep = env["open3d"], env["pybullet"]
    share = eo["share"]
    lines = [
        "# Benchmarks",
        "",
        f"Measured {result['date']} on {result['machine']['platform']}, Python "
        f"{result['machine']['python']}, {result['machine']['cpus']} CPUs (one core used unless a row "
        "says otherwise: one Embree thread, one PyBullet ray thread). Medians of repeated runs; compare the ratios, "
        "which come from the same run — this machine is noisy.",
        "",
        "## Simulator",
        "",
        "| what | value | goal |",
        "|---|---|---|",
        *_raycast_rows(rc),
        f"| features, simulator path (range image, 12,800 rays) | {ft['range_image_12800_us']:.0f} µs | |",
        f"| features, any cloud, 12,800 points | {ft['cloud_12800_us']:.0f} µs | |",
        f"| features, any cloud, 28,800 points | {ft['cloud_28800_us']:.0f} µs | |",
        f"| env steps/s, stage 4, os1-64, Open3D | {eo['steps_per_s']:.0f} ({eo['ms_per_step']:.2f} ms/step) | ≥ 300 |",
        f"| env steps/s, stage 4, os1-64, PyBullet rays | {ep['steps_per_s']:.0f} ({ep['ms_per_step']:.1f} ms/step) | |",
        f"| thesis (Gazebo + ROS) | ≈ {env['thesis_gazebo_steps_per_s']:.0f} steps/s | |",
        *_confined_rows(result.get("confined")),
        "",
        "One ray thread each is what a training environment gets (two run side by side, one a "
        "core); every core each is what one flight (`evaluate`, `replay`) can use. Open3D's "
        "share of the ratio is Embree's own cost a ray, which hardly changes with the query "
        "(an occlusion-only cast is only ≈ 20 % cheaper); PyBullet's is what varies with the "
        "scene: boxes are cheap for it, cylinders about 3× dearer (the field-obstacles rows).",
        "",
        "### Where a step goes (Open3D backend)",
        "",
        f"- LiDAR scan (12,800 rays, Embree, plus the body→world rotation of the rays): "
        f"{100 * share['lidar']:.0f} %",
        f"- physics: 24 PyBullet steps at 240 Hz with the controller in the loop: "
        f"{100 * share['physics']:.0f} %",
        f"- features (range-image min per bin): {100 * share['features']:.0f} %",
        f"- the rest (observation, reward, info, resets and new spawns): {100 * share['rest']:.0f} %",
        "",
    ]
    tr = result.get("training")
    if tr:
        lines += [
            "## Training",
            "",
            f"Stage 1, {tr['num_envs']} environment subprocesses plus the learner (both cores), "
            f"{tr['steps']} steps after a 200-step start, one gradient update per environment step.",
            "",
            "| preset | learner | batch | training steps/s |",
            "|---|---|---|---|",
            f"| thesis | {tr['thesis']['algo']} | {tr['thesis']['batch_size']} | {tr['thesis']['steps_per_s']:.0f} |",
            f"| default | {tr['default']['algo']} + expert term | {tr['default']['batch_size']} | "
            f"{tr['default']['steps_per_s']:.0f} |",
            "",
        ]
    if "replay" in result:
        lines += [
            "## Flying against recorded LiDAR",
            "",
            "| what | value | goal |",
            "|---|---|---|",
            *replay_markdown_rows(result["replay"]),
            "",
        ]
    sources = result.get("sources")
    if sources:
        lines += [
            "## Recording sources (rmfcli/bench_sources.py)",
            "",
            "| what | value | goal |",
            "|---|---|---|",
            *sources["rows"],
            "",
        ]
    if "parallel" in result:
        from rmfcli.bench_parallel import markdown_rows as parallel_rows

        lines += ["## Parallel evaluation (rmfcli/bench_parallel.py)", "", *parallel_rows(result["parallel"]), ""]  # fmt: skip
    if "sor-workers" in result:
        from rmfcli.bench_sor import markdown_rows as sor_rows

        lines += ["## SOR of a whole bag on worker processes (rmfcli/bench_sor.py)", "", *sor_rows(result["sor-workers"]), ""]  # fmt: skip
    if "closed-loop" in result:
        from rmfcli.bench_closed_loop import markdown_rows as closed_loop_rows

        lines += ["## Long replays and maps of recordings (rmfcli/bench_closed_loop.py)", "", *closed_loop_rows(result["closed-loop"]), ""]  # fmt: skip
    if "adversarial" in result:
        from rmfcli.bench_adversarial import markdown_rows as adversarial_rows

        lines += ["## The safety layer against pilots that try to crash (rmfcli/bench_adversarial.py)", *adversarial_rows(result["adversarial"]), ""]  # fmt: skip
    data = result.get("data")
    if data:
        lines += ["## Recorded data", ""]
        rows = data.get("rows") if isinstance(data, dict) else None
        if rows:
            lines += [
                *rows,
                "",
                "The scipy backend's cost is the k = 40 cKDTree query itself (the tree builds in "
                "≈ 3 ms). `scripts/scipy_sor_study.py` times, on one core, what was tried to "
                "shorten it — leaf sizes 8–64, balanced or sliding-midpoint trees, queries in the "
                "tree's order (kept: a few %), a distance bound with an exact re-query of the "
                "points it cuts off — and none brings it under 100 ms a scan on this machine.",
                "",
            ]
        else:
            lines += ["```json", json.dumps(data, indent=2), "```", ""]
    lines += [
        "## How to reproduce",
        "",
        "```sh",
        "make bench          # = .venv/bin/rmfcli bench --out docs/benchmarks.json --markdown docs/benchmarks.md",
        "```",
        "",
        "The JSON beside this file holds every number above.",
        "",
    ]
    return "\n".join(lines)


def write(result: dict[str, Any], json_path: Path | None, markdown_path: Path | None) -> None:
    """The JSON and the Markdown report, each where it is asked for (None: not written), each
    atomically; no folder is made (``rmfcli bench`` checks them before measuring)."""
    from rmfcli.outputs import write_text

    if json_path is not None:
        write_text(json_path, json.dumps(result, indent=2))
    if markdown_path is not None:
        write_text(markdown_path, markdown(result))


THESIS_ONBOARD_DECISION_MS = 150.0


def bench_replay(repeats: int = 200) -> dict[str, Any]:
    """Replay of the bundled mine flight (× real time, SOR masks cached and cold), and one
    decision — features + actor — on a 28,800-point scan, in the same run."""
    from rmfcli.controllers import VORTEX_FIELD, PotentialFieldController, baseline_gains
    from rmfcli.dataset import bundled_bag
    from rmfcli.features import FeatureParams, pointcloud_features
    from rmfcli.filtering import SorParams, statistical_outlier_removal
    from rmfcli.replay import ReplaySettings, SorMasks, load_recording, run_replay
    from rmfcli.sor_cache import prefilter

    out: dict[str, Any] = {}
    sor = SorParams()
    prefilter(bundled_bag(), sor)  # fill (or read) the cache: the replay below is the warm case
    rec = load_recording(bundled_bag())
    masks = SorMasks.of(rec, sor)
    settings = ReplaySettings(sor=sor)
    r = run_replay(
        rec, PotentialFieldController(gains=baseline_gains(VORTEX_FIELD)), settings, masks=masks
    )
    out["replay"] = {
        k: r[k]
        for k in (
            "waypoints_reached",
            "waypoints_total",
            "time_s",
            "wall_s",
            "speed_x_real_time",
            "min_clearance",
            "collisions",
            "mean_path_deviation",
            "decision_ms",
            "scans_used",
        )
    }
    # SOR is the cold replay's cost: per scan, from a few scans (the full replay would repeat
    # the same figure 300 times).
    pts = rec.clouds[len(rec.clouds) // 2]
    sor_s = _median_time_s(lambda: statistical_outlier_removal(pts, sor), 5, warmup=1)
    out["sor_ms_per_scan"] = 1e3 * sor_s
    scans_per_s = len(rec.clouds) / max(rec.duration_s, 1e-9)
    out["cold_speed_x_real_time"] = r["time_s"] / (r["wall_s"] + r["scans_used"] * sor_s)
    out["scan_rate_hz"] = scans_per_s

    # One decision on a full 28,800-point scan in the RMF body frame: features + actor.
    params = FeatureParams()
    full = rec.clouds[0]
    R = np.eye(3, dtype=np.float32)
    body = full @ R.T
    obs = np.zeros(6 + params.size, dtype=np.float32)
    actor, actor_name = _bench_actor(params)
    out["points"] = len(full)
    out["actor"] = actor_name
    out["transform_ms"] = 1e3 * _median_time_s(lambda: full @ R.T, repeats)
    out["features_ms"] = 1e3 * _median_time_s(lambda: pointcloud_features(body, params), repeats)
    out["actor_ms"] = 1e3 * _median_time_s(lambda: actor(obs), repeats)
    out["decision_ms"] = out["features_ms"] + out["actor_ms"]
    out["thesis_onboard_decision_ms"] = THESIS_ONBOARD_DECISION_MS
    return out


def _bench_actor(params: Any) -> tuple[Any, str]:
    """The shipped obstacle-avoidance policy (``rmfcli.policies``, found from any folder), else
    an untrained actor of the same shape (2 × 64, TorchScript): the time of a forward pass
    does not depend on the weights."""
    import torch
    from torch import nn

    from rmfcli.policies import shipped_policy
    from rmfcli.rl.networks import ExportedActor
    from rmfcli.rl.policy_file import Policy, load_policy

    torch.set_num_threads(1)
    trained = shipped_policy("oa")
    if trained.is_file():
        return load_policy(trained), "policies/oa.pt"
    n = 6 + params.size
    mu = nn.Sequential(
        nn.Linear(n, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 3), nn.Tanh()
    )
    module = torch.jit.script(ExportedActor(nn.Identity(), mu).eval())
    return Policy(module=module, metadata={}, path=Path("untrained")), "untrained 2 × 64 actor"


def replay_markdown_rows(rp: dict[str, Any]) -> list[str]:
    r = rp["replay"]
    return [
        f"| replay of the bundled mine flight, vortex field, SOR masks cached | "
        f"×{r['speed_x_real_time']:.0f} real time ({r['time_s']:.1f} s flown in "
        f"{r['wall_s']:.2f} s); waypoints {r['waypoints_reached']}/{r['waypoints_total']}, "
        f"min clearance {r['min_clearance']:.2f} m, {r['collisions']} would-be collisions | ≥ ×20 |",
        f"| the same replay cold (SOR k 40, n 0.01 of every scan, "
        f"{rp['sor_ms_per_scan']:.0f} ms a scan) | ×{rp['cold_speed_x_real_time']:.1f} real time | |",
        f"| decision: features of {rp['points']:,} points + actor ({rp['actor']}) | "
        f"{rp['decision_ms']:.3f} ms ({rp['features_ms']:.3f} + {rp['actor_ms']:.3f}); "
        f"thesis on board ≈ {rp['thesis_onboard_decision_ms']:.0f} ms | ≤ 1 ms |",
        f"| sensor → RMF body transform of the same scan (not in the decision) | "
        f"{rp['transform_ms']:.3f} ms | |",
    ]
